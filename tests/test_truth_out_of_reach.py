"""The truth is out of the agent's reach by construction: nothing it receives leads back to the world.

``reach.leaks`` walks every object reachable from what an agent is given - the observations
and StepInfos of ``reset`` and ``step``, Gymnasium's observation and ``info``, the agent
itself - through attributes, containers, closures and bound methods, and reports any path to
an environment, a hidden world, the hidden state, a world's own object name (the world is
renamed ``w_*`` where the agent names objects itself) or a label naming a container's
content. It replaces a guard that watched only one field (``ground_truth``), and it is shown
to catch the three channels the earlier design had (``Observation.refer``, a bound method of
the environment; ``Observation.objects``, built from the world; labels naming full cups).
"""

from __future__ import annotations

import dataclasses
import functools
import types
from dataclasses import dataclass

import pytest

import bklva.envs.gym as gym_env
import bklva.envs.robot as robot_env
from bklva.agent.robot import RobotAgent, RobotAgentConfig
from bklva.envs.gym import make
from bklva.envs.pointing_server import FeedingEnv, ScriptedPointingServer
from bklva.envs.render import CONTENT_SUFFIX
from bklva.envs.rise import RiseEnv, export_rise
from bklva.envs.robot import EnvConfig, RobotEnv
from bklva.envs.spot.env import SpotEnv
from bklva.models.client import OpenAIChat
from bklva.models.types import ModelConfig
from bklva.observation import CameraFrame, Observation, Referent
from bklva.perception.oracle import OraclePerceiver
from bklva.perception.pointing import PointingDetector
from bklva.perception.vlm import VLMConfig, VLMPerceiver
from bklva.tasks import TASKS, task_goal, task_spec
from reach import leaks, renamed_world

TASK = "empty-cup-removal"  # a full cup's content is the hidden fact


@pytest.fixture
def renamed(monkeypatch):
    made = robot_env.make_world
    renamer = lambda task, *a, **k: renamed_world(made(task, *a, **k), set(task_spec(task).named))  # noqa: E731
    monkeypatch.setattr(robot_env, "make_world", renamer)
    monkeypatch.setattr(gym_env, "make_world", renamer)


def _secrets(env: RobotEnv) -> frozenset[str]:
    return frozenset(o.name for o in env.world.objects if o.name.startswith("w_"))


def _chat(url: str) -> OpenAIChat:
    return OpenAIChat(ModelConfig(model="scripted-pointing", base_url=url, api_key="none", timeout=120, max_retries=0),
                      use_cache=False)


# -- what the environments give ------------------------------------------------------------


@pytest.mark.parametrize("task", [TASK, "cup-pick-place"])
def test_a_scene_where_the_agent_names_objects_gives_nothing_of_the_world(task, renamed):
    # As run_task makes it for a model detector (and cup-pick-place starts with cups in hand view).
    env = RobotEnv(task, config=EnvConfig(agent_names=True))
    got = [("reset", env.reset(seed=0))]
    places, _ = env.places()
    cup = sorted(n for n in places if n.startswith("w_cup"))[0]
    got.append(("resolve", env.resolve({"cup1": Referent("cup", places[cup].centre)})))
    if task == "cup-pick-place":
        assert any("cup1" in a.args for a in got[-1][1])  # its self-knowledge, in the agent's names
    # From above the cup's content is in view (its label is on the oracle channel, never here).
    got += [("step1", env.step("(movetohandviewobjectfromtop robot cup1)")),
            ("step2", env.step("(observecupcontent robot cup1 ghost)")), ("step3", env.step("(nonsense)"))]
    secrets = _secrets(env)
    assert secrets and any(m.labels for m in env.oracle_channel().view.masks)
    for name, value in got:
        assert leaks(value, name, secrets=secrets, hidden=[env.world, env.hidden_state]) == []
    env.close()


def test_the_oracle_setup_gives_the_agent_only_observations():
    env = RobotEnv(TASK)
    perceiver = OraclePerceiver()
    perceiver.connect(env.oracle_channel())
    obs = env.reset(seed=0)
    step = env.step("(movetobodyviewobject robot cup1)")
    for name, value in (("obs", obs), ("step", step)):
        assert leaks(value, name, hidden=[env.world, env.hidden_state]) == []
    # The oracle perceiver, and it alone, holds the channel: plain data, no way back to the world.
    assert leaks(perceiver, "oracle", oracle=True, hidden=[env.world, env.hidden_state]) == []
    assert perceiver.oracle.ground_truth and perceiver.oracle.objects
    env.close()


def test_labels_never_name_a_content_the_view_cannot_show():
    env = RobotEnv(TASK)
    env.reset(seed=0)
    full = [o.name for o in env.world.objects if o.type == "cup"
            and not any(a.pred == "containerempty" and a.args == (o.name,) for a in env.world.atoms)]
    assert full
    for masks in env.oracle_channel().view.masks:  # the start views: no view from above
        assert not any(n.endswith(CONTENT_SUFFIX) for n in masks.labels), masks.labels
    env.step(f"(movetohandviewobjectfromtop robot {full[0]})")
    hand = {m.camera: m for m in env.oracle_channel().view.masks}["hand"]
    assert full[0] + CONTENT_SUFFIX in hand.labels  # from above it shows, and is named
    env.close()


@pytest.fixture(scope="module")
def rise_folder(tmp_path_factory):
    env = RobotEnv(TASK, config=EnvConfig(render=False))
    perceiver = OraclePerceiver()
    perceiver.connect(env.oracle_channel())
    plan = [s.action for s in RobotAgent(task_goal(TASK), perceiver).run(env, seed=0).steps]
    folder = tmp_path_factory.mktemp("rise") / "ds"
    export_rise(TASK, folder, max_states=4, trajectories=[plan], width=160, height=120, depth=True)
    return folder


def test_a_rise_dataset_gives_nothing_of_its_states(rise_folder):
    env = RiseEnv(rise_folder, agent_names=True)
    obs = env.reset()
    places = env._places
    cup = sorted(n for n in places if n.startswith("cup"))[0]
    facts = env.resolve({"c": Referent("cup", places[cup].centre)})
    step = env.step("(movetohandviewobjectfromtop robot c)")
    hidden = [env.dataset, env.hidden_state]
    for name, value in (("obs", obs), ("resolve", facts), ("step", step)):
        # The agent named the cup itself: the dataset's names must not come back.
        assert leaks(value, name, secrets=frozenset(env.dataset.types) - {"robot", "bin1"}, hidden=hidden) == []


def test_a_robot_observation_is_images_and_self_knowledge():
    env = SpotEnv("cup-pick-place", types.SimpleNamespace(hostname="h", dry_run=True))
    env.resolve({"cup1": Referent("cup", (0.0, 1.0, 0.7))})
    assert leaks(env._observation((), None), "obs") == []
    assert not hasattr(env, "oracle_channel")


@pytest.mark.parametrize("task", sorted(TASKS))
def test_gymnasium_with_a_model_perceiver_gives_no_oracle(task, renamed):
    env_id = next(i for i, t in gym_env.TASK_IDS.items() if t == task)
    env = make(env_id, perceiver="model", width=64, height=48)
    obs, info = env.reset(seed=0)
    secrets = frozenset(n for n in env.unwrapped._types if n.startswith("w_"))
    assert secrets and "oracle" not in info and "objects" not in info
    assert all("segmentation" not in obs[c] for c in ("body", "hand"))
    base = env.unwrapped
    places, _ = base.robot_env.places()
    first = sorted(n for n in places if n.startswith("w_"))[0]
    facts = base.resolve({"it": Referent(base._types[first], places[first].centre)})
    # In the agent's own names; legal or not (a reason quotes the action as the agent said it).
    step = env.step("(movetobodyviewobject robot it)")
    # By index too: the indices, their action list and the slots name only what the agent declared.
    assert base.action_names and all("it" in a.strip("()").split() for a in base.action_names)
    by_index = env.step(0)
    assert by_index[4]["slots"][f"?{base._types[first]}1"] == "it"
    for name, value in (("reset", (obs, info)), ("resolve", facts), ("step", step), ("by_index", by_index),
                        ("robot_atoms", base.robot_atoms), ("slots", base.slots)):
        assert leaks(value, name, secrets=secrets, hidden=[env.unwrapped.robot_env.world]) == []
    env.close()


# -- the agent itself -------------------------------------------------------------------------


def test_an_agent_with_a_model_perceiver_holds_nothing_of_the_world(renamed):
    with ScriptedPointingServer() as srv:
        perceiver = VLMPerceiver(_chat(srv.base_url), config=VLMConfig(samples=1, parse_retries=0),
                                 detector=PointingDetector(_chat(srv.base_url)))
        assert not perceiver.needs_oracle
        agent = RobotAgent(task_goal(TASK), perceiver, config=RobotAgentConfig(max_steps=3))
        env = RobotEnv(TASK, config=EnvConfig(agent_names=True))
        ep = agent.run(FeedingEnv(env, srv), seed=0)
        assert ep.steps  # it found objects and acted on them
        assert leaks(agent, "agent", secrets=_secrets(env), hidden=[env.world, env.hidden_state]) == []
        env.close()


# -- the walker catches the earlier design's three channels -------------------------------------


@dataclass(frozen=True, eq=False)
class _OldFrame:
    """A camera frame of the earlier design: segmentation labels rode with the images."""

    name: str
    labels: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class _OldObservation:
    cameras: tuple
    facts: frozenset
    objects: dict
    refer: object


def test_the_walker_catches_each_channel_of_the_earlier_design(renamed):
    env = RobotEnv(TASK)
    obs = env.reset(seed=0)
    world = env.world
    full = sorted(o.name for o in world.objects if o.type == "cup"
                  and not any(a.pred == "containerempty" and a.args == (o.name,) for a in world.atoms))[0]
    leaky = _OldObservation(
        (_OldFrame("body", ("", f"{full}{CONTENT_SUFFIX}")),),
        obs.facts,
        {o.name: (o.type, o.description) for o in world.objects},  # the world's object list
        env.resolve,  # a bound method of the environment
    )
    found = leaks(leaky, "obs", secrets=_secrets(env), hidden=[world, env.hidden_state])
    paths = {line.split(":")[0] for line in found}
    assert "obs.refer.__self__" in paths  # ... whose .hidden_state lists the hidden world
    assert any(p.startswith("obs.objects") for p in paths)
    assert "obs.cameras[0].labels[1]" in paths
    # A closure over the environment, a partial and a wrapped function are followed too.
    hide = lambda: env  # noqa: E731
    assert leaks(functools.partial(print, hide), "p") == ["p.args[0].__closure__[env]: an instance of "
                                                          "bklva.envs.robot.RobotEnv (environment side); its "
                                                          ".hidden_state lists the hidden world"]
    # Without the oracle flag, the oracle channel itself is out of reach.
    assert any("oracle channel" in line for line in leaks(env.oracle_channel(), "channel"))
    # And today's observation carries none of it.
    assert isinstance(obs, Observation) and {f.name for f in dataclasses.fields(obs)} == {
        "cameras", "facts", "sensed", "shows_contents"}
    assert {f.name for f in dataclasses.fields(CameraFrame)} == {"name", "rgb", "depth", "intrinsics", "pose"}
    env.close()
