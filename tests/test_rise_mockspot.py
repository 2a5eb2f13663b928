"""Import of the reference implementation's datasets in the layout it publishes (mock_env_data/<Env>/).

The dataset below is written by hand in that layout (transition_system.yaml with objects, states
with atoms and fluent_atoms, transitions as {source, operator: {name, objects}, target},
metadata, state_mapping, optimal_path; state_info/<sid>/state_metadata.yaml and
image_metadata.yaml with several views per state), from the layout's documented keys; it
copies none of that project's files. As in the reference's own datasets, the target is a
movable container standing on the table (On(target, table)), objects_in_hand is empty where
the atoms say Holding, and transitions are listed twice.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml
from PIL import Image

from bklva.app.episode import run_task
from bklva.envs.rise import check_rise, import_reference, load_rise, rise_optimum
from bklva.errors import BklvaError

GOAL = "(inside red_block target)"
TYPES = {"table": "surface", "target": "receptacle"}
T = {"red_block": "movable_object", "green_block": "movable_object", "table": "immovable_object",
     "target": "container", "robot": "robot"}


def _a(pred: str, *args: str) -> str:
    return f"{pred}({', '.join(f'{a}:{T[a]}' for a in args)})"


def _atoms() -> dict[str, list[str]]:
    fixed = [_a("NotBlocked", "red_block"), _a("NotBlocked", "green_block"), _a("NotBlocked", "table"),
             _a("NotBlocked", "target"), _a("IsPlaceable", "red_block"), _a("IsPlaceable", "green_block"),
             _a("IsPlaceable", "target"), _a("HasFlatTopSurface", "table"), _a("NEq", "red_block", "target"),
             _a("FitsInXY", "red_block", "target"), _a("On", "target", "table"), _a("On", "green_block", "table"),
             _a("NotInsideAnyContainer", "target"), _a("NotInsideAnyContainer", "green_block"),
             _a("NotHolding", "robot", "target"), _a("NotHolding", "robot", "green_block")]
    free = [_a("HandEmpty", "robot"), _a("NotHolding", "robot", "red_block")]
    on = [_a("On", "red_block", "table"), _a("NotInsideAnyContainer", "red_block")]
    held = [_a("Holding", "robot", "red_block"), _a("NotInsideAnyContainer", "red_block")]
    reach = [_a("Reachable", "robot", "target")]
    return {"0": fixed + free + on, "1": fixed + free + on + [_a("InHandView", "robot", "red_block")],
            "2": fixed + held, "3": fixed + held + reach,
            "4": fixed + free + reach + [_a("Inside", "red_block", "target")]}


STEPS = [("0", "MoveToHandViewObject", ["robot", "red_block"], "1"),
         ("1", "PickObjectFromTop", ["robot", "red_block", "table"], "2"),
         ("2", "MoveToReachObject", ["robot", "target"], "3"),
         ("3", "DropObjectInside", ["robot", "red_block", "target"], "4"),
         # bklva's MoveToHandViewObject takes a movable; the target is a fixed receptacle there
         ("0", "MoveToHandViewObject", ["robot", "target"], "0")]


def _dump(path, doc) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))


def write_mock_env(folder, *, views: int = 2, steps=STEPS, hand: dict | None = None, optimal_path=True,
                   extra: dict | None = None):
    """A reference dataset in the published layout at ``folder`` (see the module docstring)."""
    atoms = _atoms()
    transitions = [{"source": s, "operator": {"name": op, "objects": list(args)}, "target": d}
                   for s, op, args, d in steps]
    doc = {"objects": {n: {"type": t, "parent_type": None if t == "robot" else "base_object"} for n, t in T.items()},
           "states": {sid: {"atoms": a, "fluent_atoms": [x for x in a if "Holding" in x or "Reachable" in x]}
                      for sid, a in atoms.items()},
           "transitions": transitions + transitions[:2],  # as the reference's files: some listed twice
           "metadata": {"fluent_predicates": ["Holding", "Inside", "On"], "predicate_types": {"On": ["movable_object",
                                                                                              "base_object"]}},
           "state_mapping": {"state_to_canonical": {sid: sid for sid in atoms}}}
    if optimal_path:
        doc["optimal_path"] = ["0", "1", "2", "3", "4"]
    doc.update(extra or {})
    _dump(folder / "transition_system.yaml", doc)
    rng = np.random.default_rng(0)
    for sid in atoms:
        d = folder / "state_info" / sid
        in_hand = (hand or {}).get(sid, [])  # empty while holding: the reference's own files do this
        _dump(d / "state_metadata.yaml", {
            "atom_dict": {}, "gripper_open": sid not in ("2", "3"),
            "non_vlm_atom_dict": {"On(red_block,table)": sid in ("0", "1"), "HandEmpty(robot)": sid not in ("2", "3")},
            "objects_in_hand": in_hand, "objects_in_view": ["red_block", "table", "robot", "target", "green_block"]})
        meta = {}
        for v in range(views):
            name = f"cam1.view{v}"
            if sid == "4" and v == 0:  # an array instead of a JPEG, with depth
                np.save(d / f"{name}_rgb.npy", rng.random((24, 32, 3)).astype(np.float32))
                np.save(d / f"{name}_depth.npy", np.full((24, 32), 0.7, np.float32))
                meta[name] = {"camera_name": name, "depth_path": f"{name}_depth.npy", "image_rot": None,
                              "rgb_path": f"{name}_rgb.npy"}
                continue
            Image.fromarray(rng.integers(0, 255, (24, 32, 3), np.uint8)).save(d / f"{name}_rgb.jpg")
            meta[name] = {"camera_name": name, "depth_path": None, "image_rot": None, "rgb_path": f"{name}_rgb.jpg"}
        _dump(d / "image_metadata.yaml", meta)
    return folder


def test_published_layout_imports_checks_and_runs(tmp_path):
    src = write_mock_env(tmp_path / "MockSpotBlockInTarget")
    r = import_reference(src, tmp_path / "out", goal_pddl=GOAL, goal_text="Put the red block into the target.",
                         types=TYPES)
    assert r.layout == "transition_system.yaml" and (r.states, r.transitions) == (5, 4)
    assert r.reference_optimal == 4
    notes = "\n".join(r.notes)
    assert "2 transitions listed more than once, kept once" in notes
    assert "objects_in_hand is empty where the atoms say Holding in 2 states (2, 3)" in notes
    assert "(on target table)" in notes and "MoveToHandViewObject(robot, target)" in notes
    assert {"NEq", "FitsInXY", "NotHolding", "IsPlaceable"} <= set(r.dropped_predicates)
    check = check_rise(tmp_path / "out")
    assert not check.problems
    ds = check.dataset
    assert {o.name: o.type for o in ds.objects} == {"red_block": "block", "green_block": "block", "table": "surface",
                                                    "target": "receptacle"}
    assert [v.camera for v in ds.states["s1"].views] == ["cam1.view0", "cam1.view1"]
    assert ds.states["s4"].views[0].depth is not None and ds.states["s4"].views[0].rgb.endswith(".png")
    assert ds.states["s2"].held == ("red_block",) and ds.states["s0"].held == ()
    assert rise_optimum(ds) == 4
    result = run_task(None, rise=ds, render=True)
    assert result.success and (result.executed, result.optimal, result.spl) == (4, 4, 1.0)


def test_objects_in_hand_that_contradicts_the_atoms(tmp_path):
    src = write_mock_env(tmp_path / "ref", hand={"2": ["green_block"]})
    with pytest.raises(BklvaError, match=r"state_info/2/state_metadata.yaml: objects_in_hand: \['green_block'\] but "
                                         r"state 2's atoms .* say Holding\(robot, red_block\)"):
        import_reference(src, tmp_path / "out", goal_pddl=GOAL, types=TYPES)
    write_mock_env(tmp_path / "ok", hand={"2": ["red_block"], "3": ["red_block"]})
    r = import_reference(tmp_path / "ok", tmp_path / "out2", goal_pddl=GOAL, types=TYPES)
    assert not any("objects_in_hand is empty" in n for n in r.notes)


def test_a_target_that_moves_needs_a_movable_type(tmp_path):
    steps = STEPS[:4] + [("4", "PickObjectFromTop", ["robot", "target", "table"], "0")]
    src = write_mock_env(tmp_path / "ref", steps=steps)
    ts = yaml.safe_load((src / "transition_system.yaml").read_text())
    ts["states"]["4"]["atoms"].remove(_a("On", "target", "table"))
    (src / "transition_system.yaml").write_text(yaml.safe_dump(ts))
    with pytest.raises(BklvaError, match=r"\(on target table\) holds in some states and not in others, so the "
                                         r"dataset moves target.*--type target=block"):
        import_reference(src, tmp_path / "out", goal_pddl=GOAL, types=TYPES)


def _edit(src, rel, change):
    p = src / rel
    doc = yaml.safe_load(p.read_text())
    change(doc)
    p.write_text(yaml.safe_dump(doc))


@pytest.mark.parametrize("rel, change, message", [
    ("transition_system.yaml", lambda d: d.pop("states"), "transition_system.yaml: states: must be a mapping"),
    ("transition_system.yaml", lambda d: d["transitions"][1]["operator"].pop("objects"),
     r"transitions\[1\].operator: must be a mapping with 'name' and a list 'objects'"),
    ("transition_system.yaml", lambda d: d["transitions"][0].update(target="9"),
     r"transitions\[0\].target: state '9' is not in 'states'"),
    ("transition_system.yaml", lambda d: d["transitions"][0].update(target="../../x"),
     r"transitions\[0\].target: state id '../../x' is not letters"),
    ("transition_system.yaml", lambda d: d["transitions"].append(
        {"source": "0", "operator": {"name": "MoveToHandViewObject", "objects": ["robot", "red_block"]}, "target": "2"}),
     r"transitions\[7\]: MoveToHandViewObject\(robot, red_block\) from '0' leads to '2', but an earlier"),
    ("transition_system.yaml", lambda d: d["states"]["1"]["atoms"].append(7), r"states.1.atoms\[\d+\]: must be a string"),
    ("transition_system.yaml", lambda d: d.update(optimal_path=["0", "8"]), r"optimal_path\[1\]: state '8'"),
    ("state_info/1/state_metadata.yaml", lambda d: d.update(objects_in_view=["red_block", "mug"]),
     r"state_info/1/state_metadata.yaml: objects_in_view\[1\]: 'mug' is not an object"),
    ("state_info/1/state_metadata.yaml", lambda d: d.update(gripper_opn=True),
     r"state_metadata.yaml: unknown key 'gripper_opn' \(did you mean 'gripper_open'\?\)"),
    ("state_info/1/state_metadata.yaml", lambda d: d.update(gripper_open="yes"), "gripper_open: must be true or false"),
    ("state_info/1/state_metadata.yaml", lambda d: d.update(objects_in_hand="red_block"),
     "objects_in_hand: must be a list"),
    ("state_info/1/image_metadata.yaml", lambda d: d["cam1.view1"].update(rgb_path="../0/cam1.view0_rgb.jpg"),
     r"image_metadata.yaml: cam1.view1.rgb_path: '../0/cam1.view0_rgb.jpg' is not inside the state's folder"),
    ("state_info/1/image_metadata.yaml", lambda d: d["cam1.view1"].update(rgb_path="nope.jpg"),
     r"cam1.view1.rgb_path: 'nope.jpg' does not exist"),
    ("state_info/1/image_metadata.yaml", lambda d: d["cam1.view1"].update(rgb_pth="x"), "unknown key 'rgb_pth'"),
])
def test_each_mismatch_is_one_line_naming_file_and_key(tmp_path, rel, change, message):
    src = write_mock_env(tmp_path / "ref")
    _edit(src, rel, change)
    with pytest.raises(BklvaError, match=message) as e:
        import_reference(src, tmp_path / "out", goal_pddl=GOAL, types=TYPES)
    assert len(str(e.value).splitlines()) == 1
    assert not (tmp_path / "out").exists()  # nothing written before everything reads


def test_missing_state_info_and_broken_images(tmp_path):
    src = write_mock_env(tmp_path / "ref")
    (src / "state_info" / "3" / "state_metadata.yaml").unlink()
    with pytest.raises(BklvaError, match="cannot read state 3's state_metadata.yaml: no such file"):
        import_reference(src, tmp_path / "out", goal_pddl=GOAL, types=TYPES)
    src = write_mock_env(tmp_path / "ref2")
    (src / "state_info" / "1" / "cam1.view1_rgb.jpg").write_bytes(b"\xff\xd8\xff\xe0 not a jpeg")
    with pytest.raises(BklvaError, match="image_metadata.yaml: cam1.view1: the image does not decode"):
        import_reference(src, tmp_path / "out2", goal_pddl=GOAL, types=TYPES)


def test_published_layout_on_the_command_line(tmp_path):
    src = write_mock_env(tmp_path / "ref")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "bklva.cli", "rise", "import", str(src), str(out), "--goal", GOAL,
           "--type", "table=surface", "--type", "target=receptacle"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"wrote {out / 'rise.json'}: 5 states, 4 transitions; left out (belief or derived): ")
    assert "  note: objects_in_hand is empty where the atoms say Holding" in r.stdout
    assert "the dataset's optimal_path: 4 steps; bklva's optimum: 4" in r.stdout
    r = subprocess.run([sys.executable, "-m", "bklva.cli", "rise", "check", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    r = subprocess.run([sys.executable, "-m", "bklva.cli", "run", "--rise", str(out), "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("success: goal known to hold; steps 4, optimal 4, SPL 1.00")
    _edit(src, "state_info/2/state_metadata.yaml", lambda d: d.update(objects_in_view=5))
    r = subprocess.run(cmd + ["--overwrite"], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "state_info/2/state_metadata.yaml: objects_in_view: must be a list" in r.stderr


def test_cups_named_by_the_reference_get_a_hint(tmp_path):
    # The reference's cups are containers it picks without looking inside; as bklva cups they need
    # to be known empty first, so the import says how to type them.
    src = write_mock_env(tmp_path / "ref")
    for rel in [p.relative_to(src) for p in src.rglob("*.yaml")]:
        text = (src / rel).read_text().replace("red_block", "red_cup")
        (src / rel).write_text(text)
    with pytest.raises(BklvaError, match=r"hint: red_cup is typed cup from the name; .* --type red_cup=block"):
        import_reference(src, tmp_path / "out", goal_pddl="(inside red_cup target)", types=TYPES)
    r = import_reference(src, tmp_path / "out2", goal_pddl="(inside red_cup target)",
                         types={**TYPES, "red_cup": "block"})
    assert r.states == 5


# -- a drawer-cleaning dataset with hand views of fixed objects --------------------------------
# As the reference's DrawerCleaning does, the robot turns its hand camera to the drawer and to the
# box (MoveToHandViewObject on a container bklva types as fixed), giving states that differ only
# by InHandView(robot, drawer) or InHandView(robot, box); where the hand camera looks at the
# drawer, objects_in_hand names it. Written by this test, in the published layout.
DT = {"drawer": "container", "box": "container", "red_block": "movable_object", "robot": "robot"}
DRAWER_TYPES = {"drawer": "drawer", "box": "receptacle"}


def _d(pred: str, *args: str) -> str:
    return f"{pred}({', '.join(f'{a}:{DT[a]}' for a in args)})"


def write_drawer_env(folder):
    base = [_d("NotBlocked", "drawer"), _d("NotBlocked", "box"), _d("Reachable", "robot", "drawer"),
            _d("HasFlatTopSurface", "box"), _d("NotInsideAnyContainer", "box"), _d("IsPlaceable", "red_block")]
    free, looking = [_d("HandEmpty", "robot")], [_d("InHandView", "robot", "drawer")]
    closed = base + free + [_d("Inside", "red_block", "drawer"), _d("DrawerClosed", "drawer")]
    opened = base + free + [_d("Inside", "red_block", "drawer"), _d("DrawerOpen", "drawer"),
                            _d("NotBlocked", "red_block")]
    held = base + [_d("DrawerOpen", "drawer"), _d("NotBlocked", "red_block"), _d("Holding", "robot", "red_block"),
                   _d("NotInsideAnyContainer", "red_block")]
    states = {"0": closed, "1": closed + looking, "2": opened + looking,
              "3": opened + looking + [_d("InHandView", "robot", "red_block")],
              "4": held + looking, "5": held + looking + [_d("Reachable", "robot", "box")],
              "6": held + [_d("Reachable", "robot", "box"), _d("InHandView", "robot", "box")],
              "7": base + free + [_d("DrawerOpen", "drawer"), _d("NotBlocked", "red_block"),
                                  _d("Reachable", "robot", "box"), _d("Inside", "red_block", "box")]}
    steps = [("0", "MoveToHandViewObject", ["robot", "drawer"], "1"),  # a view of the fixed drawer
             ("1", "MoveToHandViewObject", ["robot", "drawer"], "1"),
             ("1", "OpenDrawer", ["robot", "drawer"], "2"),
             ("2", "MoveToHandViewObjectInContainer", ["robot", "red_block", "drawer"], "3"),
             ("3", "PickObjectFromContainer", ["robot", "red_block", "drawer"], "4"),
             ("4", "MoveToReachObject", ["robot", "box"], "5"),
             ("5", "MoveToHandViewObject", ["robot", "box"], "6"),  # a view of the fixed box
             ("6", "DropObjectInside", ["robot", "red_block", "box"], "7")]
    _dump(folder / "transition_system.yaml", {
        "objects": {n: {"type": t, "parent_type": None if t == "robot" else "movable_object"} for n, t in DT.items()},
        "states": {sid: {"atoms": a, "fluent_atoms": []} for sid, a in states.items()},
        "transitions": [{"source": s, "operator": {"name": op, "objects": a}, "target": d} for s, op, a, d in steps]})
    rng = np.random.default_rng(1)
    for sid in states:
        d = folder / "state_info" / sid
        _dump(d / "state_metadata.yaml", {
            "gripper_open": sid not in ("4", "5", "6"), "objects_in_view": ["drawer", "box", "red_block", "robot"],
            "objects_in_hand": ["drawer"] if sid == "1" else ["red_block"] if sid == "4" else []})
        Image.fromarray(rng.integers(0, 255, (24, 32, 3), np.uint8)).save(d / "cam1.view0_rgb.jpg")
        _dump(d / "image_metadata.yaml", {"cam1.view0": {"camera_name": "hand_color_image", "rgb_path":
                                                         "cam1.view0_rgb.jpg", "depth_path": None, "image_rot": 0}})
    return folder


def test_hand_views_of_fixed_objects_are_views_not_lost_states(tmp_path):
    src = write_drawer_env(tmp_path / "MockSpotDrawer")
    r = import_reference(src, tmp_path / "out", goal_pddl="(inside red_block box)", types=DRAWER_TYPES)
    notes = "\n".join(r.notes)
    # States 1 and 6 are states 0 and 5 with the hand camera on the drawer or the box: kept as those
    # states, their images as extra views; nothing is cut off.
    assert (r.states, r.transitions) == (6, 5), notes
    assert "2 states differ from another only by a view of a fixed object" in notes
    assert "objects_in_hand names a fixed object in 1 states (1)" in notes
    assert "no kept transition reaches" not in notes
    check = check_rise(tmp_path / "out")
    assert not check.problems
    ds = check.dataset
    views = ds.states["s0"].views
    assert [(v.camera, v.extra) for v in views] == [("cam1.view0", False), ("cam1.view0-s1", True)]
    assert ds.states["s0"].held == () and ds.states["s4"].held == ("red_block",)
    assert rise_optimum(ds) == 5
    result = run_task(None, rise=ds, render=True)
    assert result.success and (result.executed, result.optimal) == (5, 5), result.reason


def test_a_drawer_dataset_with_hand_views_checks_and_runs_on_the_command_line(tmp_path):
    src = write_drawer_env(tmp_path / "ref")
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "bklva.cli", "rise", "import", str(src), str(out), "--goal",
                        "(inside red_block box)", "--type", "drawer=drawer", "--type", "box=receptacle"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "6 states, 5 transitions" in r.stdout
    r = subprocess.run([sys.executable, "-m", "bklva.cli", "rise", "check", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    r = subprocess.run([sys.executable, "-m", "bklva.cli", "run", "--rise", str(out), "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("success: goal known to hold; steps 5, optimal 5"), r.stdout
