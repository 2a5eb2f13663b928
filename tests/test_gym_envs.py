"""The robot tasks as registered Gymnasium environments (bklva.envs.gym)."""

from __future__ import annotations

import importlib.util
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import bklva.envs  # noqa: F401  (registers the ids)
from bklva.envs._ids import TASK_IDS
from bklva.app.gym import run_agent
from bklva.envs.gym import BklvaGymEnv, GymEnvironment, make
from bklva.errors import BklvaError
from bklva.pddl.model import Atom
from bklva.tasks import robot_domain


@pytest.mark.parametrize("env_id", sorted(TASK_IDS))
def test_check_env_passes_without_warnings(env_id):
    env = gymnasium.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    env.close()


@pytest.mark.parametrize("kwargs", [{"render": False}, {"perceiver": "model", "width": 64, "height": 48}])
def test_check_env_passes_on_the_variants(kwargs):
    env = gymnasium.make("bklva/SortWeight-v0", **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("env_id", sorted(TASK_IDS))
def test_spaces_and_the_action_mapping(env_id):
    env = gymnasium.make(env_id)
    base = env.unwrapped
    obs, info = env.reset(seed=2)
    assert obs in env.observation_space
    assert set(obs) == {"body", "hand", "robot"}
    assert set(obs["body"]) == {"rgb", "depth", "segmentation", "intrinsics", "pose"}
    assert len(base.action_names) == len(set(base.action_names)) <= env.action_space.n
    assert list(info["named_mask"]) == [1] * len(base.action_names) + [0] * (env.action_space.n - len(base.action_names))
    for i, name in enumerate(base.action_names):
        assert base.action_index(name) == i and base.action_name(i) == name
        assert name.startswith("(") and name.split()[0][1:] in {a.name for a in robot_domain().actions}
    # The current object set is what the robot has seen: no action names anything else.
    seen = set(info["objects"]) | {"robot"} | {x for a in info["facts"] for x in a.args}
    assert all(set(name.strip("()").split()[1:]) <= seen for name in base.action_names)
    # The robot vector says what info["facts"] says, over the fixed atom table.
    assert {base.robot_atoms[i] for i in np.flatnonzero(obs["robot"])} == {
        a for a in info["facts"] if a in set(base.robot_atoms)}
    # The oracle channel is in info, and nowhere in the observation.
    assert isinstance(info["oracle"]["ground_truth"], dict) or hasattr(info["oracle"]["ground_truth"], "get")
    assert all(isinstance(v, np.ndarray) for cam in ("body", "hand") for v in obs[cam].values())
    env.close()


def test_action_list_grows_with_discovered_objects_and_keeps_its_indices():
    env = gymnasium.make("bklva/DrawerCleaning-v0", render=False)
    base = env.unwrapped
    _, info = env.reset(seed=0)
    before = base.action_names
    assert not any("block1" in a for a in before)  # inside the closed drawer: not seen yet
    # An index past the current list is an illegal no-op that says why.
    _, reward, _, _, info = env.step(len(before))
    assert not info["legal"] and "names no action yet" in info["reason"] and reward == 0.0
    _, _, _, _, info = env.step(base.action_index("(opendrawer robot drawer1)"))
    assert info["legal"]
    after = base.action_names
    assert after[:len(before)] == before and any("block1" in a for a in after[len(before):])
    assert sum(info["named_mask"]) == len(after) <= env.action_space.n
    with pytest.raises(BklvaError, match="outside 0"):
        env.step(env.action_space.n)


def test_model_perceiver_has_no_segmentation_and_no_render_has_no_cameras():
    env = gymnasium.make("bklva/CupPickPlace-v0", perceiver="model")
    obs, _ = env.reset(seed=0)
    assert "segmentation" not in obs["body"] and obs in env.observation_space
    env = gymnasium.make("bklva/CupPickPlace-v0", render=False)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"robot"} and obs in env.observation_space


def test_sizes_and_noise_are_make_kwargs():
    env = gymnasium.make("bklva/DrawerCleaning-v0", drawers=2, objects=3, noise_wrong=0.2, render=False)
    base = env.unwrapped
    env.reset(seed=0)
    names = {o.name for o in base.robot_env.world.objects}
    assert {"drawer1", "drawer2", "block1", "block2", "block3"} <= names
    assert base.perceiver().noise.wrong == 0.2
    assert env.action_space.n > len(base.action_names) > 0


@pytest.mark.parametrize("kwargs, match", [
    ({"cupz": 3}, "unknown keyword 'cupz'.*did you mean 'cups'"),
    ({"cups": 99}, "must be an integer from 1 to 8"),
    ({"noise_wrong": 1.5}, "noise_wrong must be a probability"),
    ({"render_mode": "ansi"}, "render_mode 'ansi' is not supported"),
    ({"perceiver": "vlm"}, "perceiver 'vlm' is not one of"),
])
def test_bad_make_kwargs_are_one_clear_error(kwargs, match):
    with pytest.raises(BklvaError, match=match):
        gymnasium.make("bklva/CupPickPlace-v0", **kwargs)


def test_unknown_id_is_named():
    with pytest.raises(BklvaError, match="did you mean 'bklva/SortWeight-v0'"):
        make("bklva/SortWieght-v0")


def test_step_by_index_and_by_text_terminated_and_reward():
    env = gymnasium.make("bklva/CupPickPlace-v0", cups=1, render=False)
    base = env.unwrapped
    env.reset(seed=0)
    # An illegal action changes nothing and says why.
    obs, reward, terminated, truncated, info = env.step(base.action_index("(placeobjectinside robot cup1 box1)"))
    assert not info["legal"] and info["reason"] and reward == 0.0 and not terminated
    # By index, then by PDDL text (the plan bklva's agent finds for this world).
    results = [env.step(base.action_index("(pickobjectfromtop robot cup1 table1)")),
               env.step("(placeobjectinside robot cup1 box1)")]
    legal = [r[4]["legal"] for r in results]
    assert all(legal), [r[4]["reason"] for r in results]
    *_, (obs, reward, terminated, truncated, info) = results
    assert terminated and reward == 1.0 and not truncated
    assert base.robot_env.goal_reached()


def test_time_limit_truncates():
    env = gymnasium.make("bklva/EmptyCupRemoval-v0", render=False, max_episode_steps=3)
    assert isinstance(env, gymnasium.wrappers.TimeLimit) or "TimeLimit" in repr(env)
    env.reset(seed=0)
    flags = [env.step(0)[3] for _ in range(3)]
    assert flags == [False, False, True]


def test_registered_default_step_limit_is_the_cli_limit():
    env = gymnasium.make("bklva/SortWeight-v0", render=False)
    assert env.spec.max_episode_steps == 200


def test_render_returns_the_body_camera():
    env = gymnasium.make("bklva/CupPickPlace-v0", render_mode="rgb_array", width=64, height=48)
    obs, _ = env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
    assert np.array_equal(frame, obs["body"]["rgb"])


def test_record_video_writes_an_mp4(tmp_path):
    if importlib.util.find_spec("moviepy") is None:
        pytest.skip("RecordVideo needs moviepy, which is not installed")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(gymnasium.make("bklva/CupPickPlace-v0", render_mode="rgb_array", width=64, height=48),
                      str(tmp_path), episode_trigger=lambda i: True, disable_logger=True)
    env.reset(seed=0)
    for a in range(4):
        env.step(a)
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 0


@pytest.mark.parametrize("env_id, task", sorted(TASK_IDS.items()))
def test_bklva_agent_runs_on_gymnasium_make(env_id, task):
    from bklva.agent.robot import RobotAgent
    from bklva.envs.robot import EnvConfig, RobotEnv
    from bklva.perception.oracle import OraclePerceiver
    from bklva.tasks import task_goal

    env = gymnasium.make(env_id, render=False)
    ep = run_agent(env, seed=3)
    robot = RobotEnv(task, config=EnvConfig(render=False))
    oracle = OraclePerceiver()
    oracle.connect(robot.oracle_channel())
    direct = RobotAgent(task_goal(task), oracle).run(robot, seed=3)
    assert ep.success, ep.reason
    assert env.unwrapped.robot_env.goal_reached()
    # The adapter changes nothing the agent sees: the same actions as on RobotEnv itself.
    assert [s.action for s in ep.steps] == [s.action for s in direct.steps]


def test_adapter_refuses_other_envs():
    with pytest.raises(BklvaError, match="needs a bklva environment"):
        GymEnvironment(gymnasium.make("CartPole-v1"))


def test_oracle_channel_only_in_info():
    env = gymnasium.make("bklva/DrawerCleaning-v0", render=False)
    obs, info = env.reset(seed=0)
    truth = info["oracle"]["ground_truth"]
    assert any(isinstance(a, Atom) for a in truth)
    flat = repr(obs)
    assert "drawer1" not in flat and "inside" not in flat  # arrays only, no names or atoms


def test_direct_construction_matches_registered():
    a = BklvaGymEnv("sort-weight", render=False)
    b = gymnasium.make("bklva/SortWeight-v0", render=False).unwrapped
    assert a.action_names == b.action_names and a.robot_atoms == b.robot_atoms


def test_bklva_agent_runs_through_wrappers(tmp_path):
    if importlib.util.find_spec("moviepy") is None:
        pytest.skip("RecordVideo needs moviepy, which is not installed")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(gymnasium.make("bklva/CupPickPlace-v0", render_mode="rgb_array", width=64, height=48),
                      str(tmp_path), episode_trigger=lambda i: True, disable_logger=True)
    ep = run_agent(env, seed=0)
    env.close()
    assert ep.success, ep.reason
    assert list(tmp_path.glob("*.mp4"))


# -- Gymnasium's conventions: vector envs, the action space, the legality mask ----------------------

@pytest.mark.parametrize("env_id", sorted(TASK_IDS))
def test_async_vector_env_with_rendering(env_id):
    import pickle

    venv = gymnasium.vector.AsyncVectorEnv(
        [lambda: gymnasium.make(env_id, render_mode="rgb_array", width=64, height=48)] * 2)
    try:
        obs, info = venv.reset(seed=[0, 1])
        assert obs["body"]["rgb"].shape == (2, 48, 64, 3)
        for _ in range(3):
            obs, reward, terminated, truncated, info = venv.step(venv.action_space.sample())
        assert info["action_mask"].shape == (2, venv.single_action_space.n)
        frames = venv.render()
        assert frames is not None and len(frames) == 2 and frames[0].shape == (48, 64, 3)
    finally:
        venv.close()
    env = gymnasium.make(env_id, render_mode="rgb_array", width=64, height=48)
    _, info = env.reset(seed=0)
    assert pickle.loads(pickle.dumps(info)).keys() == info.keys()  # what a worker sends back


def test_async_vector_env_with_spawned_workers():
    # A spawned worker imports nothing of the parent: Gymnasium's "module:id" form imports bklva.envs.
    venv = gymnasium.vector.AsyncVectorEnv(
        [lambda: gymnasium.make("bklva.envs:bklva/CupPickPlace-v0", render_mode="rgb_array", width=32, height=24)] * 2,
        context="spawn")
    try:
        venv.reset(seed=0)
        venv.step(np.array([0, 1]))
    finally:
        venv.close()


@pytest.mark.parametrize("action", [None, 1.7, 1.0, np.float64(2.0), np.array([3]), [1, 2], (1,), "", b"3",
                                    np.array([[1]]), np.uint64(2**63), 10**30, -1, 10_000, object()])
def test_step_accepts_exactly_what_discrete_contains(action):
    env = gymnasium.make("bklva/CupPickPlace-v0", render=False)
    base = env.unwrapped
    base.reset(seed=0)
    if isinstance(action, str):
        _, _, _, _, info = base.step(action)  # PDDL text: bklva's own extension, judged as an action
        assert not info["legal"]
        return
    assert not base.action_space.contains(action)
    with pytest.raises(ValueError) as e:
        base.step(action)
    assert isinstance(e.value, BklvaError) and len(str(e.value).splitlines()) == 1


@pytest.mark.parametrize("action", [0, True, np.int64(2), np.int8(1), np.array(2), np.array(3, dtype=np.uint8)])
def test_step_takes_every_integer_form_discrete_takes(action):
    base = gymnasium.make("bklva/CupPickPlace-v0", render=False).unwrapped
    base.reset(seed=0)
    assert base.action_space.contains(action)
    _, _, _, _, info = base.step(action)
    assert info["action"] == base.action_names[int(action)]


@pytest.mark.parametrize("value", [True, False, 1.0, "2", None, np.float32(2)])
def test_sizes_that_are_not_integers_are_refused(value):
    with pytest.raises(BklvaError, match="must be an integer"):
        gymnasium.make("bklva/DrawerCleaning-v0", drawers=value)
    assert gymnasium.make("bklva/DrawerCleaning-v0", drawers=np.int64(2), render=False).unwrapped.task


@pytest.mark.parametrize("env_id", sorted(TASK_IDS))
@pytest.mark.parametrize("perceiver", ["oracle", "model"])
def test_action_mask_is_the_legality_of_each_index(env_id, perceiver):
    env = gymnasium.make(env_id, render=False, perceiver=perceiver)
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=3)
    checked = legal_seen = 0
    for t in range(40):
        if perceiver == "model" and t % 10 == 0:
            info = _declare_all(env, t)
        mask, named = info["action_mask"], info["named_mask"]
        assert mask.dtype == np.int8 and mask.shape == (env.action_space.n,) and not np.any(mask & ~named)
        # A masked-random step (as a MaskablePPO would take) half the time, any named index otherwise.
        pool = np.flatnonzero(mask) if t % 2 == 0 and mask.any() else np.flatnonzero(named)
        a = int(rng.choice(pool))
        obs, _, terminated, truncated, after = env.step(a)
        assert bool(after["legal"]) == bool(mask[a]), (a, after["reason"])
        checked += 1
        legal_seen += bool(mask[a])
        info = after
        if terminated or truncated:
            obs, info = env.reset(seed=t)
            if perceiver == "model":
                info = _declare_all(env, t)
    assert checked == 40 and legal_seen > 0


def _declare_all(env, t: int) -> dict:
    """As a model's agent would, declare a name for every object where it stands (the test reads the
    positions off the simulator; the agent's detector would find them), plus one phantom; the info
    of a look at nothing shows the indices that follow."""
    from bklva.observation import Referent

    base = env.unwrapped
    places, _ = base.robot_env.places()
    refs = {f"thing{i}": Referent(base._types[n], places[n].centre) for i, n in enumerate(sorted(places))}
    base.resolve({**base.robot_env._names.referents, **refs, f"ghost{t}": Referent("cup", (9.0, 9.0, 9.0))})
    _, _, _, _, info = env.step(f"(lookatposition robot ghost{t})")
    return info


def test_model_perceiver_indices_name_only_declared_objects():
    env = gymnasium.make("bklva/CupPickPlace-v0", render=False, perceiver="model")
    base = env.unwrapped
    obs, info = env.reset(seed=0)
    world = set(base.robot_env.world.types) - {"robot"}
    # Nothing declared yet: no index names an action, the slots are free, the vector knows the hand.
    assert info["action_names"] == () and not info["named_mask"].any() and not info["action_mask"].any()
    assert info["slots"] == {"?cup1": None, "?cup2": None, "?receptacle1": None, "?surface1": None}
    assert {base.robot_atoms[i] for i in np.flatnonzero(obs["robot"])} == {Atom("handempty", ("robot",))}
    assert not any(set(a.args) & world for a in base.robot_atoms)
    from bklva.observation import Referent

    places, _ = base.robot_env.places()
    cup = sorted(n for n in places if n.startswith("cup"))[0]
    # Declared in this order: the cup takes ?cup1, a phantom cup ?cup2, a third cup finds no slot.
    base.resolve({"mug": Referent("cup", places[cup].centre), "ghost": Referent("cup", (5.0, 5.0, 1.0)),
                  "extra": Referent("cup", (6.0, 5.0, 1.0))})
    assert base.slots == {"?cup1": "mug", "?cup2": "ghost", "?receptacle1": None, "?surface1": None}
    names = base.action_names
    assert names and all(set(a.strip("()").split()[1:]) <= {"robot", "mug", "ghost"} for a in names)
    assert len(names) <= env.action_space.n
    obs, _, _, _, info = env.step(base.action_index("(movetoreachobject robot mug)"))
    assert info["legal"] and info["action_names"] == names and info["slots"]["?cup1"] == "mug"
    assert Atom("reachable", ("robot", "?cup1")) in {base.robot_atoms[i] for i in np.flatnonzero(obs["robot"])}
    # Honest: the phantom's actions are named, and illegal (no body answers to it), as the mask says.
    i = base.action_index("(movetoreachobject robot ghost)")
    assert info["named_mask"][i] == 1 and info["action_mask"][i] == 0
    _, _, _, _, after = env.step(i)
    assert not after["legal"]
    # A later declaration keeps the indices already given and appends the new ones.
    table = sorted(n for n in places if n.startswith("table"))[0]
    base.resolve({**base.robot_env._names.referents, "top": Referent("surface", places[table].centre)})
    assert base.action_names[:len(names)] == names and len(base.action_names) > len(names)
    assert not any(set(a.strip("()").split()) & world for a in base.action_names)
    env.close()
