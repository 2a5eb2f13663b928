"""The RISE check: every malformed-dataset class gives its error with the JSON path; warnings do not block."""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from bklva.envs.rise import check_rise, load_rise, rise_optimum, rise_schema, validate_rise
from bklva.errors import BklvaError
from rise_samples import block_in_box, write


def _problems(tmp_path, change) -> list[str]:
    doc = block_in_box()
    change(doc)
    folder = write(tmp_path / "ds", doc)
    return validate_rise(folder)


def _state(doc, sid):
    return next(s for s in doc["states"] if s["id"] == sid)


def test_the_hand_made_dataset_is_valid(tmp_path):
    result = check_rise(write(tmp_path / "ds", block_in_box()))
    assert result.problems == () and result.warnings == ()
    assert result.dataset.task == "block-in-box" and result.dataset.sizes == {"block": 1, "receptacle": 1, "surface": 1}


def _drop(key):
    return lambda d: d.pop(key)


CASES = [
    # (what is wrong, the change, the JSON path and message expected in the one problem)
    ("a top-level transitions list", lambda d: d.update(transitions=[]),
     "$.transitions: unknown key 'transitions'"),
    ("images instead of views", lambda d: d["states"][0].update(images=["a.png"]),
     "$.states[0].images: unknown key 'images'"),
    ("a misspelt key", lambda d: d["objects"][0].update(descripton="x"),
     "$.objects[0].descripton: unknown key 'descripton' (did you mean 'description'?)"),
    ("no goal", _drop("goal_pddl"), "$: missing required key 'goal_pddl'"),
    ("no states", lambda d: d.update(states=[]), "$.states: a dataset needs at least one state"),
    ("success as text", lambda d: d["states"][0]["transitions"][0].update(success="yes"),
     "$.states[0].transitions[0].success: must be a boolean, found \"yes\""),
    ("args as text", lambda d: d["states"][0]["transitions"][0].update(args="robot block1"),
     "$.states[0].transitions[0].args: must be an array"),
    ("a nested atom", lambda d: d["states"][0]["atoms"].append("(not (on block1 box1))"),
     "is not an atom"),
    ("a bad viewpoint", lambda d: d["states"][0].update(viewpoint={"mode": "sideways"}),
     "$.states[0].viewpoint.mode: 'sideways' is not one of"),
    ("a wrong format", lambda d: d.update(format="graph"), "$.format: must be \"rise\", found \"graph\""),
    ("a 2x2 pose", lambda d: d["states"][0].update(views=[{"camera": "c", "rgb": "photos/start.png",
                                                           "pose": [[1, 0], [0, 1]]}]),
     "$.states[0].views[0].pose"),
    ("an unknown type", lambda d: d["objects"][2].update(type="bx"),
     "$.objects[2].type: unknown type 'bx'"),
    ("an unknown predicate", lambda d: d["states"][0]["atoms"].append("(onn block1 table1)"),
     "unknown predicate 'onn'"),
    ("an unknown operator", lambda d: d["states"][0]["transitions"][0].update(operator="pickup"),
     "$.states[0].transitions[0].operator: unknown operator 'pickup'"),
    ("an argument of the wrong type", lambda d: d["states"][0]["transitions"][0].update(args=["robot", "table1"]),
     "$.states[0].transitions[0].args: (movetohandviewobject robot table1)"),
    ("a transition to an unknown state", lambda d: d["states"][0]["transitions"][0].update(to="lookd"),
     "$.states[0].transitions[0].to: (movetohandviewobject robot block1): transition to an unknown state 'lookd' "
     "(did you mean 'looked'?)"),
    ("two outcomes for one action", lambda d: d["states"][0]["transitions"].append(
        {"operator": "movetohandviewobject", "args": ["robot", "block1"], "success": False, "to": "start"}),
     "$.states[0].transitions[2]: a second transition for (movetohandviewobject robot block1)"),
    ("a duplicate state id", lambda d: d["states"].append({"id": "start", "atoms": []}),
     "$.states[7].id: duplicate state id 'start'"),
    ("an unknown initial state", lambda d: d.update(initial="begin"), "$.initial: unknown initial state 'begin'"),
    ("a goal naming an unknown object", lambda d: d.update(goal_pddl="(inside block2 box1)"), "$.goal_pddl:"),
    ("held without the holding atom", lambda d: _state(d, "looked").update(held=["block1"]),
     "$.states[1].held: 'held' is ['block1'] but the atoms say no (holding robot ...) atom"),
    ("holding without held", lambda d: _state(d, "held").pop("held"),
     "$.states[2].held: 'held' is [] but the atoms say (holding robot block1)"),
    ("an unreachable state", lambda d: d["states"].append({"id": "orphan", "atoms": START_COPY(),
                                                            "transitions": [_back()]}),
     "$.states[7]: state 'orphan' cannot be reached from the initial state 'start'"),
    ("a goal no state satisfies", lambda d: d.update(goal_pddl="(and (inside block1 box1) (on block1 table1))"),
     "$.goal_pddl: the goal holds in no state of the dataset"),
    ("a goal cut off by a failing transition", lambda d: _state(d, "over")["transitions"][0].update(success=False),
     "$.goal_pddl: the goal holds in 'done' but no path of successful transitions from 'start' reaches"),
]


def START_COPY():
    return list(block_in_box()["states"][0]["atoms"])


def _back():
    return {"operator": "movetohandviewobject", "args": ["robot", "block1"], "success": True, "to": "start"}


@pytest.mark.parametrize("what, change, expected", CASES, ids=[c[0] for c in CASES])
def test_each_malformed_dataset_gives_its_error_with_the_json_path(tmp_path, what, change, expected):
    problems = _problems(tmp_path, change)
    assert problems, what
    assert any(expected in p for p in problems), problems
    assert all(p.startswith(str(tmp_path / "ds" / "rise.json") + ": $") for p in problems), problems
    with pytest.raises(BklvaError) as err:
        load_rise(tmp_path / "ds")
    assert err.value.path == str(tmp_path / "ds" / "rise.json")


def test_unknown_names_list_what_is_known(tmp_path):
    text = "\n".join(_problems(tmp_path, lambda d: (d["objects"][2].update(type="bx"),)))
    assert "types: " in text and "block cup sealedbox - movable" in text
    text = "\n".join(_problems(tmp_path, lambda d: d["states"][0]["atoms"].append("(onn block1 table1)")))
    assert "predicates: " in text and "containerempty" in text and "(did you mean 'on'?)" in text
    text = "\n".join(_problems(tmp_path, lambda d: d["states"][0]["transitions"][0].update(operator="pickup")))
    assert "operators: movetoreachobject" in text and "placeobjectinside" in text


def test_a_truncated_image_is_an_error(tmp_path):
    folder = write(tmp_path / "ds", block_in_box())
    photo = folder / "photos" / "held.jpg"
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)).save(photo, quality=90)
    photo.write_bytes(photo.read_bytes()[: photo.stat().st_size // 2])  # cut short, as by a failed copy
    doc = json.loads((folder / "rise.json").read_text())
    _state(doc, "held")["views"] = [{"camera": "phone", "rgb": "photos/held.jpg"}]
    (folder / "rise.json").write_text(json.dumps(doc))
    with Image.open(photo) as im:  # its header reads: only decoding the pixels finds the fault
        assert im.size == (160, 120)
    (problem,) = validate_rise(folder)
    assert "$.states[2].views[0].rgb: photos/held.jpg is not a readable image" in problem


def test_depth_of_the_wrong_size_is_an_error(tmp_path):
    folder = write(tmp_path / "ds", block_in_box())
    np.save(folder / "photos" / "d.npy", np.ones((10, 10), np.float32))
    doc = json.loads((folder / "rise.json").read_text())
    doc["states"][0]["views"][0]["depth"] = "photos/d.npy"
    (folder / "rise.json").write_text(json.dumps(doc))
    (problem,) = validate_rise(folder)
    assert "$.states[0].views[0].depth: photos/d.npy is 10x10 but the image is 32x24" in problem


def test_a_dataset_without_a_task_name_takes_the_folders(tmp_path):
    doc = block_in_box()
    doc.pop("task")
    assert load_rise(write(tmp_path / "kitchen", doc)).task == "kitchen"


def test_warnings_do_not_block(tmp_path):
    doc = block_in_box()
    # A dead end that is not the goal, and a success the domain's precondition does not allow.
    doc["states"].append({"id": "stuck", "atoms": START_COPY(), "transitions": []})
    doc["states"][0]["transitions"].append({"operator": "movetobodyviewobject", "args": ["robot", "block1"],
                                            "success": True, "to": "stuck"})
    _state(doc, "stuck")["atoms"] = START_COPY() + ["(inview robot block1)"]
    _state(doc, "looked")["transitions"].append({"operator": "placeobjectinside", "args": ["robot", "block1", "box1"],
                                                 "success": True, "to": "done"})
    result = check_rise(write(tmp_path / "ds", doc))
    assert result.problems == ()
    text = "\n".join(result.warnings)
    assert len(result.warnings) == 2, result.warnings
    assert "$.states[7]: state 'stuck' has no successful transition" in text
    assert "$.states[1].transitions[1]: (placeobjectinside robot block1 box1) succeeds here, but its precondition" in text
    # The shortcut the domain does not allow does not shorten the optimum.
    assert rise_optimum(result.dataset) == 4


def test_the_schema_is_valid_json_schema_and_ships_with_the_package():
    from jsonschema import Draft202012Validator

    Draft202012Validator.check_schema(rise_schema())
    r = subprocess.run([sys.executable, "-m", "bklva.cli", "rise", "schema"], capture_output=True, text=True)
    assert r.returncode == 0 and json.loads(r.stdout) == rise_schema()


def test_check_on_the_command_line(tmp_path):
    folder = write(tmp_path / "ds", block_in_box())
    r = subprocess.run([sys.executable, "-m", "bklva.cli", "rise", "check", str(folder)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "a valid RISE dataset: task block-in-box, 3 objects, 7 states" in r.stdout and "in 4 steps at best" in r.stdout
    doc = copy.deepcopy(block_in_box())
    doc["states"][0]["atom"] = doc["states"][0].pop("atoms")
    write(tmp_path / "bad", doc)
    r = subprocess.run([sys.executable, "-m", "bklva.cli", "rise", "check", str(tmp_path / "bad")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.splitlines()
    assert any(line.endswith("$.states[0].atom: unknown key 'atom' (did you mean 'atoms'?); allowed here: atoms, "
                             "held, id, note, transitions, viewpoint, views, visible") for line in lines), lines
    assert any(line.endswith("$.states[0]: missing required key 'atoms'") for line in lines), lines
    assert lines[-1] == f"bklva: 2 problem(s) in {tmp_path / 'bad'}"


def test_a_target_state_the_domain_would_not_produce_is_a_warning(tmp_path):
    doc = block_in_box()
    _state(doc, "looked")["atoms"].remove("(notblocked box1)")  # forgotten while copying the atoms
    result = check_rise(write(tmp_path / "ds", doc))
    assert result.problems == ()
    assert any(w.endswith("$.states[0].transitions[0]: (movetohandviewobject robot block1) leads to 'looked', whose "
                          "atoms are not what the robot domain's effects make of 'start' (the plan expects "
                          "+(notblocked box1) there)") for w in result.warnings), result.warnings


@pytest.mark.parametrize("content, message", [
    ("[" * 100_000 + "]" * 100_000, "nested more than 64 levels deep"),
    ('{"a":' * 500 + "1" + "}" * 500, "nested more than 64 levels deep"),
    (b"\xff\xfe{}", "not UTF-8 text"),
])
def test_index_that_is_too_deep_or_not_text(tmp_path, content, message):
    from bklva.envs.rise import check_rise

    (tmp_path / "rise.json").write_bytes(content.encode() if isinstance(content, str) else content)
    result = check_rise(tmp_path)
    assert result.dataset is None and len(result.problems) == 1 and message in result.problems[0]


def test_index_that_is_a_fifo_is_refused_unread(tmp_path):
    import os

    from bklva.envs.rise import check_rise

    os.mkfifo(tmp_path / "rise.json")
    result = check_rise(tmp_path)  # a blocking read would hang here
    assert "not a regular file" in result.problems[0]
