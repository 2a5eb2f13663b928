"""RISE datasets: export, validation, and the environment that replays them."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from bklva.agent.robot import RobotAgent
from bklva.envs.rise import RiseEnv, export_rise, load_rise, parse_atom, validate_rise
from bklva.envs.robot import EnvConfig, RobotEnv
from bklva.errors import BklvaError
from bklva.pddl.model import Atom
from bklva.perception.oracle import OraclePerceiver
from bklva.tasks import task_goal

try:
    import pybullet  # noqa: F401

    RENDER = True
except ImportError:
    RENDER = False

W, H = 160, 120
OPEN = "(opendrawer robot drawer1)"
LOOK = "(observedrawercontent robot drawer1)"


def _run(task: str, env):
    perceiver = OraclePerceiver()
    perceiver.connect(env.oracle_channel())
    return RobotAgent(task_goal(task), perceiver).run(env, seed=0)


@pytest.mark.parametrize("images", sorted({False, RENDER}))
@pytest.mark.parametrize("task", ["drawer-cleaning", "empty-cup-removal", "cup-pick-place"])
def test_round_trip_replays_the_simulated_episode(tmp_path, task, images):
    sim = _run(task, RobotEnv(task, config=EnvConfig(W, H, render=images)))
    actions = [s.action for s in sim.steps]
    assert sim.success, sim.reason
    export_rise(task, tmp_path / "rise", max_states=30, trajectories=[actions], width=W, height=H, images=images,
                depth=True)
    env = RiseEnv(tmp_path / "rise")
    replay = _run(task, env)
    assert replay.success == sim.success, replay.reason
    assert [s.action for s in replay.steps] == actions
    assert env.goal_reached()
    if images:
        obs = env.reset()
        assert [c.name for c in obs.cameras] == ["body", "hand"]
        cam, masks = obs.cameras[0], env.oracle_channel().view.masks[0]
        assert cam.rgb.shape == (H, W, 3) and cam.depth.shape == (H, W) and cam.depth.dtype == np.float32
        assert masks.segmentation.max() < len(masks.labels) and cam.depth.max() > 0
    else:
        assert env.reset().cameras == ()


def test_export_is_deterministic_across_hash_seeds(tmp_path):
    code = ("import sys; from bklva.envs.rise import export_rise; "
            "export_rise('drawer-cleaning', sys.argv[1], max_states=60, images=False, sizes={'drawers': 2})")
    texts = []
    for hs in ("1", "2"):
        out = tmp_path / f"d{hs}"
        subprocess.run([sys.executable, "-c", code, str(out)], check=True, env={**os.environ, "PYTHONHASHSEED": hs})
        texts.append((out / "rise.json").read_text())
    assert texts[0] == texts[1]
    assert json.loads(texts[0])["initial"] == "s0000"


def test_trajectory_states_are_kept_beyond_max_states(tmp_path):
    said = []
    export_rise("drawer-cleaning", tmp_path / "r", max_states=1, trajectories=[[OPEN, LOOK]], images=False,
                log=said.append)
    assert len(said) == 2 and said[0].startswith("warning: stopped at 2 states (max_states 1)"), said
    assert said[1].startswith("writing 2 states without images to ") and said[1].endswith(" of index")
    # Cut short, the export does not reach the goal: the full check says so, the names still read.
    assert any("$.goal_pddl" in p for p in validate_rise(tmp_path / "r"))
    ds = load_rise(tmp_path / "r", graph=False)
    assert len(ds.states) == 2
    start = ds.states[ds.initial]
    edges = {t.action: t for t in start.transitions}
    assert edges[OPEN].success and edges[OPEN].to != ds.initial
    opened = ds.states[edges[OPEN].to]
    assert Atom("draweropen", ("drawer1",)) in opened.atoms
    # A sensing action changes nothing: it leads back to the same state.
    assert {t.action: t for t in opened.transitions}[LOOK].to == opened.id
    # Failing actions stay where they are.
    closing = edges["(closedrawer robot drawer1)"]
    assert not closing.success and closing.to == ds.initial


# --------------------------------------------------------------------------- a small folder with a photo


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    """A tiny dataset whose initial state carries a user photograph (no depth, no segmentation)."""
    folder = tmp_path_factory.mktemp("rise") / "small"
    plan = [s.action for s in _run("drawer-cleaning", RobotEnv("drawer-cleaning", config=EnvConfig(render=False))).steps]
    export_rise("drawer-cleaning", folder, max_states=3, trajectories=[plan], images=False)
    photo = folder / "states" / "s0000" / "photo.png"
    photo.parent.mkdir(parents=True)
    Image.fromarray(np.full((12, 16, 3), 200, np.uint8)).save(photo)
    _edit(folder, lambda d: d["states"][0].update(views=[{"camera": "photo", "rgb": "states/s0000/photo.png"}]))
    return folder


def _edit(folder: Path, change) -> None:
    path = folder / "rise.json"
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc, indent=1))


@pytest.fixture
def broken(small, tmp_path) -> Path:
    return Path(shutil.copytree(small, tmp_path / "copy"))


def _only_problem(folder: Path) -> str:
    problems = validate_rise(folder)
    assert len(problems) == 1, problems
    with pytest.raises(BklvaError) as err:
        load_rise(folder)
    assert err.value.path == str(folder / "rise.json")
    assert problems[0] in str(err.value)
    return problems[0]


def test_the_small_folder_is_valid_and_its_photo_is_served(small):
    assert validate_rise(small) == []
    env = RiseEnv(small)
    obs = env.reset()
    (cam,) = obs.cameras
    (masks,) = env.oracle_channel().view.masks
    assert cam.name == "photo" and cam.rgb.shape == (12, 16, 3) and masks.labels == ("",)
    assert not cam.depth.any() and not masks.segmentation.any()
    # The state's visible list, not the segmentation (and only on the oracle channel).
    assert set(env.oracle_channel().view.objects) == {"box1", "cabinet1", "drawer1"}


def test_missing_image(broken):
    (broken / "states" / "s0000" / "photo.png").unlink()
    msg = _only_problem(broken)
    assert "$.states[0].views[0].rgb: missing rgb file states/s0000/photo.png" in msg


def test_image_that_is_not_an_image(broken):
    (broken / "states" / "s0000" / "photo.png").write_text("not a png")
    assert "not a readable image" in _only_problem(broken)


def test_unknown_state_in_a_transition(broken):
    _edit(broken, lambda d: d["states"][0]["transitions"][0].update(to="s0042"))
    msg = _only_problem(broken)
    assert "$.states[0].transitions[0].to" in msg and "unknown state 's0042'" in msg


def test_transition_to_nowhere(broken):
    _edit(broken, lambda d: d["states"][1]["transitions"][2].pop("to"))
    msg = _only_problem(broken)
    assert "$.states[1].transitions[2]: missing required key 'to'" in msg


def test_paths_must_stay_inside_the_folder(broken):
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(broken.parent / "outside.png")
    _edit(broken, lambda d: d["states"][0]["views"][0].update(rgb="../outside.png"))
    assert "'../outside.png' points outside the dataset folder" in _only_problem(broken)
    _edit(broken, lambda d: d["states"][0]["views"][0].update(rgb=str(broken.parent / "outside.png")))
    assert "is absolute" in _only_problem(broken)


def test_malformed_json_names_the_line(broken):
    lines = (broken / "rise.json").read_text().splitlines()
    lines[4] += ","  # the fifth line already ends in a comma: now it has two
    (broken / "rise.json").write_text("\n".join(lines))
    problems = validate_rise(broken)
    assert len(problems) == 1 and "rise.json:5: malformed JSON" in problems[0], problems
    with pytest.raises(BklvaError) as err:
        load_rise(broken)
    assert err.value.line == 5


def test_unknown_names_are_reported_together(broken):
    def change(d):
        s = d["states"][0]
        s["atoms"].append("(on block7 box1)")
        s["visible"].append("ghost")
        s["transitions"][0]["operator"] = "opendrawr"

    _edit(broken, change)
    problems = validate_rise(broken)
    assert len(problems) == 3, problems
    text = "\n".join(problems)
    assert "$.states[0].atoms[" in text and "atom (on block7 box1): unknown object 'block7'" in text
    assert "$.states[0].visible[3]: unknown object 'ghost'" in text
    assert "$.states[0].transitions[0].operator: unknown operator 'opendrawr' (did you mean 'opendrawer'?)" in text


def test_unsupported_version(broken):
    _edit(broken, lambda d: d.update(version=99))
    assert "$.version: unsupported format version 99; this bklva reads version 1" in _only_problem(broken)


def test_unknown_initial_state(broken):
    _edit(broken, lambda d: d.update(initial="start"))
    assert "unknown initial state 'start'" in _only_problem(broken)


def test_missing_index(tmp_path):
    (problem,) = validate_rise(tmp_path)
    assert "rise.json: no such file" in problem
    with pytest.raises(BklvaError):
        load_rise(tmp_path)


# --------------------------------------------------------------------------- stepping


def test_steps_follow_the_transitions(small):
    env = RiseEnv(small)
    env.reset()
    obs, info = env.step("(opendrawer robot box1)")
    assert not info.legal
    assert info.reason == ("the dataset has no transition for (opendrawer robot box1) "
                           "from state 's0000'")
    obs, info = env.step("(closedrawer robot drawer1)")
    assert not info.legal and "precondition does not hold" in info.reason and env.current_state == "s0000"
    obs, info = env.step(OPEN)
    assert info.legal and obs.sensed is None and env.current_state != "s0000"
    here = env.current_state
    obs, info = env.step(LOOK)
    assert info.legal and env.current_state == here
    assert obs.sensed == Atom("containerempty", ("drawer1",))
    assert env.oracle_channel().view.ground_truth[obs.sensed] is False
    assert env.step("pick it up")[1].reason.startswith("pick it up: not an action call")


def test_step_before_reset(small):
    with pytest.raises(BklvaError, match="before reset"):
        RiseEnv(small).step(OPEN)


def test_export_refuses_a_folder_it_did_not_write(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(BklvaError, match="not empty"):
        export_rise("drawer-cleaning", tmp_path, max_states=2, images=False)
    with pytest.raises(BklvaError, match="refusing"):
        export_rise("drawer-cleaning", tmp_path, max_states=2, images=False, overwrite=True)
    export_rise("drawer-cleaning", tmp_path / "r", max_states=2, images=False)
    export_rise("drawer-cleaning", tmp_path / "r", max_states=3, images=False, overwrite=True)
    assert len(load_rise(tmp_path / "r", graph=False).states) == 3


def test_parse_atom():
    assert parse_atom(" (On Cup1  table1) ") == Atom("on", ("cup1", "table1"))
    for bad in ("on cup1", "()", "(not (on a b))"):
        with pytest.raises(BklvaError):
            parse_atom(bad)


def test_export_without_pybullet_asks_for_images_false(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pybullet", None)  # makes "import pybullet" fail
    with pytest.raises(BklvaError, match="images=False"):
        export_rise("drawer-cleaning", tmp_path / "r", max_states=2, images=True)


def test_a_look_at_a_position_shows_the_view_that_sees_it_best(tmp_path):
    # A state with three views: two of the ordinary observation, and an extra one (another viewpoint
    # of the same state) that only a look at a position shows. Each view's camera looks along +z from
    # its own place; the look picks the unshown view whose image has the position nearest its centre.
    from rise_samples import block_in_box, write

    doc = block_in_box()
    folder = tmp_path / "ds"
    (folder / "photos").mkdir(parents=True)
    K = [[30.0, 0.0, 16.0], [0.0, 30.0, 12.0], [0.0, 0.0, 1.0]]

    def view(name, x, shade, **extra):
        Image.fromarray(np.full((24, 32, 3), shade, np.uint8)).save(folder / f"photos/{name}.png")
        pose = [[1.0, 0, 0, x], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]
        return {"camera": name, "rgb": f"photos/{name}.png", "intrinsics": K, "pose": pose, **extra}

    doc["states"][0]["views"] = [view("left", -1.0, 50), view("right", 1.0, 90), view("far", 3.0, 130, extra=True)]
    write(folder, doc)
    load_rise(folder)  # it checks
    env = RiseEnv(folder, agent_names=True)
    obs = env.reset()
    assert [c.name for c in obs.cameras] == ["left", "right"]  # the extra view is not in the ordinary observation
    env.resolve({"thing1": ("block", (2.9, 0.0, 2.0)), "thing2": ("block", (-1.0, 0.0, 2.0))})
    obs, info = env.step("(lookatposition robot thing1)")
    assert info.legal and [c.name for c in obs.cameras] == ["far"] and "'far'" in info.note
    # Every view shown: the best one for thing2's position again, and the note says it is no new evidence.
    obs, info = env.step("(lookatposition robot thing2)")
    assert info.legal and [c.name for c in obs.cameras] == ["left"] and "no new evidence" in info.note
    _, info = env.step("(lookatposition robot thing7)")
    assert not info.legal and "thing7 is not an object the agent has declared" in info.reason
    # A state with one view: the same images again, said so (here in the dataset's own names).
    env = RiseEnv(folder)
    env.reset()
    assert env.step("(movetohandviewobject robot block1)")[1].legal
    obs, info = env.step("(lookatposition robot block1)")
    assert info.legal and "holds one view" in info.note and [c.name for c in obs.cameras] == ["phone"]


def test_an_agent_that_looks_at_positions_in_a_rise_dataset_is_told_the_images_repeat(tmp_path):
    # False points found tentative objects; the agent looks at their positions. An exported dataset
    # without extra views (--extra-views 0) shows both its views at every step, so each such look repeats
    # them, and the record says so (tests/test_rise_export_views.py: with extra views, it does not).
    from bklva.app.episode import run_task
    from bklva.app.registry import ModelOptions, Perception, build_perception
    from bklva.perception.oracle import NoiseModel

    plan = [s.action for s in run_task("cup-pick-place", seed=0, render=False).episode.steps]
    export_rise("cup-pick-place", tmp_path / "ds", seed=0, depth=True, max_states=40, trajectories=[plan], extra_views=0)
    noise = NoiseModel(seed=3)
    perceiver, server = build_perception(Perception(scripted_pointing="false=2"), ModelOptions(), noise)
    try:
        r = run_task(None, rise=load_rise(tmp_path / "ds"), perceiver=perceiver, pointing_server=server,
                     compute_optimal=False, max_steps=40)
    finally:
        server.close()
    assert r.success, r.reason
    looks = [s for s in r.episode.steps if s.action.startswith("(lookatposition ")]
    assert looks and all("no new evidence" in s.perception["environment"] for s in looks)
    assert all("environment" not in s.perception for s in r.episode.steps if s not in looks)
