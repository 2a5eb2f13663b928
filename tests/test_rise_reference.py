"""Import of the reference implementation's datasets (its mock Spot environment's graph.json folders).

The folder below is written by hand in that format, from its documented fields (graph.json's
"observations" and "transitions", transition_system.json's "objects" and "states" with their
atoms, images/<state>/rgb.npy and depth.npy); it copies none of that project's files.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from bklva.envs.rise import import_reference, load_rise, rise_optimum
from bklva.errors import BklvaError
from bklva.app.episode import run_task

GOAL = "(inside block1 target)"
TYPES = {"table": "surface", "target": "receptacle"}


def _reference(folder, *, keys=None, with_ts_transitions=False):
    base = ["HandEmpty(robot:robot)", "NotBlocked(block1:movable_object)", "NotBlocked(table:immovable_object)",
            "NotBlocked(target:container)", "IsPlaceable(block1:movable_object)",
            "HasFlatTopSurface(table:immovable_object)", "NEq(block1:movable_object, table:immovable_object)",
            "Unknown_ContainerEmpty(target:container)"]
    on = ["On(block1:movable_object, table:immovable_object)", "NotInsideAnyContainer(block1:movable_object)",
          "NotHolding(robot:robot, block1:movable_object)"]
    holding = [a for a in base if not a.startswith("HandEmpty")] + ["Holding(robot:robot, block1:movable_object)",
                                                                     "NotInsideAnyContainer(block1:movable_object)"]
    atoms = {"0": base + on, "1": base + on + ["InHandView(robot:robot, block1:movable_object)"], "2": holding,
             "3": holding + ["Reachable(robot:robot, target:container)"],
             "4": base + ["Inside(block1:movable_object, target:container)", "Reachable(robot:robot, target:container)"]}
    steps = keys or [("0", "MoveToHandViewObject(robot, block1)", "1"),
                     ("1", "PickObjectFromTop(robot:robot, block1:movable_object, table:immovable_object)", "2"),
                     ("2", "MoveToReachObject(robot, target)", "3"), ("3", "DropObjectInside(robot, block1, target)", "4")]
    graph = {"observations": {k: {"gripper_open": True, "objects_in_view": ["block1", "table", "target"],
                                  "objects_in_hand": ["block1"] if k in ("2", "3") else []} for k in atoms},
             "transitions": {k: {} for k in atoms}}
    for src, op, dst in steps:
        graph["transitions"][src][op] = dst
    ts = {"objects": {"block1": {"type": "movable_object", "parent_type": "base_object"},
                      "table": {"type": "immovable_object", "parent_type": "base_object"},
                      "target": {"type": "container", "parent_type": "movable_object"}},
          "states": {k: {"atoms": v, "fluent_atoms": []} for k, v in atoms.items()}}
    if with_ts_transitions:
        ts["transitions"] = [[src, {"name": op.split("(")[0], "objects": [a.strip() for a in op[op.index("(") + 1:-1].split(",")]},
                              dst] for src, op, dst in steps]
    folder.mkdir(parents=True)
    (folder / "graph.json").write_text(json.dumps(graph, indent=2))
    (folder / "transition_system.json").write_text(json.dumps(ts, indent=2))
    rng = np.random.default_rng(0)
    for k in atoms:
        (folder / "images" / k).mkdir(parents=True)
        rgb = rng.random((24, 32, 3)).astype(np.float32) if k != "4" else rng.integers(0, 255, (24, 32, 3), np.uint8)
        np.save(folder / "images" / k / "rgb.npy", rgb)
        np.save(folder / "images" / k / "depth.npy", np.full((24, 32), 0.8, np.float32))
    return folder


@pytest.mark.parametrize("with_ts_transitions", [False, True])
def test_import_checks_and_runs(tmp_path, with_ts_transitions):
    src = _reference(tmp_path / "ref", with_ts_transitions=with_ts_transitions)
    r = import_reference(src, tmp_path / "out", goal_pddl=GOAL, goal_text="Put the block into the target.", types=TYPES)
    assert (r.states, r.transitions) == (5, 4)
    assert "NEq" in r.dropped_predicates and "Unknown_ContainerEmpty" in r.dropped_predicates
    ds = load_rise(tmp_path / "out")
    assert {o.name: o.type for o in ds.objects} == {"block1": "block", "table": "surface", "target": "receptacle"}
    s0 = ds.states["s0"]
    assert s0.views[0].depth is not None and s0.held == () and ds.states["s2"].held == ("block1",)
    assert str(sorted(s0.atoms)[0]).startswith("(")
    assert rise_optimum(ds) == 4
    result = run_task(None, rise=ds, render=True)
    assert result.success and (result.executed, result.optimal, result.spl) == (4, 4, 1.0)
    from PIL import Image

    with Image.open(tmp_path / "out" / s0.views[0].rgb) as im:
        assert im.size == (32, 24) and im.mode == "RGB"


def test_operators_named_without_arguments_are_resolved_from_the_states(tmp_path):
    bare = [("0", "MoveToHandViewObject", "1"), ("1", "PickObjectFromTop", "2"), ("2", "MoveToReachObject", "3"),
            ("3", "DropObjectInside", "4")]
    src = _reference(tmp_path / "ref", keys=bare)
    import_reference(src, tmp_path / "out", goal_pddl=GOAL, types=TYPES)
    ds = load_rise(tmp_path / "out")
    # Walking to the table would be legal too; only walking to the target leads to state 3's atoms.
    assert [t.action for t in ds.states["s2"].transitions] == ["(movetoreachobject robot target)"]
    assert ds.states["s1"].transitions[0].action == "(pickobjectfromtop robot block1 table)"
    assert rise_optimum(ds) == 4


def test_the_goal_of_a_task(tmp_path):
    src = _reference(tmp_path / "ref")
    with pytest.raises(BklvaError, match="give goal_pddl"):
        import_reference(src, tmp_path / "out", types=TYPES)


@pytest.mark.parametrize("step, message", [
    (("0", "PickObjectFromTop", "1"), "names no arguments, and no call of pickobjectfromtop fits the two states' atoms"),
    (("0", "SweepIntoContainer(robot, block1, target)", "1"), "operator 'SweepIntoContainer' does not map"),
    (("0", "PickObjectFromTop(robot, block1)", "1"), "PickObjectFromTop takes 3 arguments"),
    (("0", "MoveToHandViewObject(robot, block1)", "9"), "names a state not in 'observations'"),
])
def test_transitions_that_do_not_map(tmp_path, step, message):
    src = _reference(tmp_path / "ref", keys=[step])
    with pytest.raises(BklvaError, match=message.replace("(", r"\(").replace(")", r"\)")):
        import_reference(src, tmp_path / "out", goal_pddl=GOAL, types=TYPES)
    assert not (tmp_path / "out").exists()  # nothing written before everything maps


def test_predicates_and_types_that_do_not_map(tmp_path):
    src = _reference(tmp_path / "ref")
    ts = json.loads((src / "transition_system.json").read_text())
    ts["states"]["1"]["atoms"].append("Glowing(block1:movable_object)")
    (src / "transition_system.json").write_text(json.dumps(ts))
    with pytest.raises(BklvaError, match="predicate 'Glowing' of atom 'Glowing\\(block1:movable_object\\)' does not map"):
        import_reference(src, tmp_path / "out", goal_pddl=GOAL, types=TYPES)
    with pytest.raises(BklvaError, match="no bklva type for table \\(reference type immovable_object\\), target"):
        import_reference(src, tmp_path / "out", goal_pddl=GOAL)
    with pytest.raises(BklvaError, match="'bx' for 'target' is not a type of the robot domain"):
        import_reference(src, tmp_path / "out", goal_pddl=GOAL, types={"table": "surface", "target": "bx"})


def test_import_on_the_command_line(tmp_path):
    src = _reference(tmp_path / "ref")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "bklva.cli", "rise", "import", str(src), str(out), "--goal", GOAL,
           "--type", "table=surface", "--type", "target=receptacle"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"wrote {out / 'rise.json'}: 5 states, 4 transitions; left out (belief or derived): ")
    r = subprocess.run([sys.executable, "-m", "bklva.cli", "run", "--rise", str(out), "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("success: goal known to hold; steps 4, optimal 4, SPL 1.00")
    r = subprocess.run(cmd[:-4], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "no bklva type for" in r.stderr
    (tmp_path / "ref" / "graph.json").write_text("{")
    r = subprocess.run(cmd + ["--overwrite"], capture_output=True, text=True)
    assert r.returncode == 2 and "graph.json:1: malformed JSON" in r.stderr


def test_deeply_nested_graph_json_is_one_error(tmp_path):
    src = tmp_path / "ref"
    src.mkdir()
    (src / "graph.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(BklvaError, match="nested too deeply"):
        import_reference(src, tmp_path / "out", goal_pddl=GOAL, types=TYPES)


def test_state_ids_that_would_climb_out_of_the_dataset_are_refused(tmp_path):
    src = _reference(tmp_path / "ref")
    graph = json.loads((src / "graph.json").read_text())
    graph["observations"]["../../x"] = graph["observations"]["0"]
    (src / "graph.json").write_text(json.dumps(graph))
    with pytest.raises(BklvaError, match=r"state id '\.\./\.\./x' is not letters, digits"):
        import_reference(src, tmp_path / "out", goal_pddl=GOAL, types=TYPES)
    assert not (tmp_path / "out").exists() and not (tmp_path / "x").exists()
