"""The robot tasks with the exact oracle: solved, near-optimal, deterministic, blind to what is hidden."""

from __future__ import annotations

import re

import pytest

from bklva.agent.robot import RobotAgent
from bklva.envs.robot import EnvConfig, RobotEnv
from bklva.errors import BklvaError
from bklva.app.episode import run_task
from bklva.evaluation.metrics import optimal_length, spl
from bklva.evaluation.records import read_episode
from bklva.perception.oracle import NoiseModel, OraclePerceiver
from bklva.tasks import TASKS, make_world, task_goal

SEEDS = range(4)


@pytest.mark.parametrize("task", sorted(TASKS))
@pytest.mark.parametrize("seed", SEEDS)
def test_exact_oracle_solves_every_task(task, seed):
    r = run_task(task, seed=seed, render=False)
    assert r.success, r.reason
    assert r.optimal is not None and r.executed >= r.optimal
    assert r.spl >= 0.75, f"{r.executed} steps against an optimum of {r.optimal}"


def test_default_optima_match_the_reference_where_the_paper_gives_them():
    assert optimal_length(make_world("cup-pick-place", 0)) == TASKS["cup-pick-place"].reference_optimum
    assert optimal_length(make_world("drawer-cleaning", 0)) == TASKS["drawer-cleaning"].reference_optimum


@pytest.mark.parametrize("task", sorted(TASKS))
def test_same_seed_same_episode(task):
    a = run_task(task, seed=2, render=False, noise=NoiseModel(0.1, 0.05, seed=2)).episode
    b = run_task(task, seed=2, render=False, noise=NoiseModel(0.1, 0.05, seed=2)).episode
    assert [s.action for s in a.steps] == [s.action for s in b.steps]
    assert a.reason == b.reason


def _oracle(env) -> OraclePerceiver:
    """The oracle perceiver, connected to the environment's oracle channel (what run_task does)."""
    perceiver = OraclePerceiver()
    perceiver.connect(env.oracle_channel())
    return perceiver


# That nothing the agent receives leads back to the hidden world: tests/test_truth_out_of_reach.py.


def test_agent_does_not_know_what_a_closed_drawer_holds():
    env = RobotEnv("drawer-cleaning", config=EnvConfig(render=False))
    ep = RobotAgent(task_goal("drawer-cleaning"), _oracle(env)).run(env, seed=0)
    assert ep.success
    # Before the drawer opens, nothing the agent holds names what is inside it.
    assert [o["name"] for o in ep.initial["objects"]] == ["box1", "cabinet1", "drawer1"]
    assert not any(re.search(r"\bblock\d", a) for a in ep.initial["known_true"] + ep.initial["known_false"])
    assert ep.steps[0].new_objects == ("block1", "block2")


def test_picking_a_full_cup_is_illegal():
    env = RobotEnv("empty-cup-removal", config=EnvConfig(render=False))
    env.reset(seed=0)
    full = next(o.name for o in env.world.objects if o.type == "cup"
                and not any(a.pred == "containerempty" and a.args == (o.name,) for a in env.world.atoms))
    table = next(a.args[1] for a in env.world.atoms if a.pred == "on" and a.args[0] == full)
    assert env.step(f"(movetohandviewobjectfromtop robot {full})")[1].legal
    _, info = env.step(f"(pickobjectfromtop robot {full} {table})")
    assert not info.legal and "precondition" in info.reason


def test_wrong_answers_end_in_a_recorded_outcome_never_a_crash():
    outcomes = [run_task(t, seed=s, render=False, noise=NoiseModel(0.1, 0.0, seed=s), compute_optimal=False)
                for t in sorted(TASKS) for s in range(5)]
    for r in outcomes:
        assert r.reason
        assert r.success or any(w in r.reason for w in ("illegal", "stuck", "limit"))


def test_spl_bounds():
    assert spl(False, 9, 9) == 0.0
    assert spl(True, 9, 12) == pytest.approx(0.75)
    assert spl(True, 9, 5) == 1.0  # never above one, even if a record claims fewer steps
    assert spl(True, None, 5) is None  # a success whose optimum is unknown: n/a, not a failure's 0
    assert spl(False, None, 5) == 0.0


def test_episode_record_is_written_as_it_happens(tmp_path):
    r = run_task("drawer-cleaning", seed=0, render=False, out_dir=tmp_path / "run")
    lines = read_episode(tmp_path / "run")
    kinds = [l["type"] for l in lines]
    assert kinds[0] == "episode" and kinds[1] == "initial" and kinds[-1] == "summary"
    assert kinds.count("step") == r.executed
    replans = [l["replan"] for l in lines if l["type"] == "step" and l["replan"]]
    assert any("new object" in x for x in replans)
    assert lines[-1]["spl"] == pytest.approx(r.spl)


def test_bad_task_names_and_sizes():
    with pytest.raises(BklvaError, match="did you mean 'sort-weight'"):
        make_world("sort-wieght")
    with pytest.raises(BklvaError, match="must be an integer from 1 to 128"):
        make_world("empty-cup-removal", sizes={"cups": 200})


def test_a_look_at_a_position_is_legal_and_turns_the_cameras():
    env = RobotEnv("cup-pick-place", config=EnvConfig(width=64, height=48))
    env.reset(seed=0)
    cup = next(n for n, t in env.world.types.items() if t == "cup")
    obs, info = env.step(f"(lookatposition robot {cup})")  # the world's own names: the body is the position
    assert info.legal and env._view.target == cup and len(obs.cameras) == 2
    env.close()
    from bklva.envs.render import _target_point
    from bklva.tasks.scene import SceneState, Viewpoint

    assert list(_target_point(SceneState((), (0.0, 0.0)), Viewpoint("hand", None, (0.1, 0.2, 0.3)), {})) == [0.1, 0.2, 0.3]
