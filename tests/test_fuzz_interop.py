"""Property-based fuzzing of the interop readers: RISE datasets (the reference implementation's
published layout, its earlier graph.json layout, bklva's own rise.json) and Spot site files.

For every generated input the reader gives a result or one ``BklvaError`` (one line): never
another exception, never a hang (``fuzz.no_hang``). The inputs are a valid dataset or file with
one part replaced by generated data (any YAML/JSON value, text, bytes), or wholly generated
text, so the examples reach deep into each reader rather than stopping at the first key.
The budget is the seeded "ci" profile (tests/conftest.py); ``--hypothesis-profile=long`` runs more.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from bklva.envs.rise import import_reference, load_rise
from bklva.envs.spot import load_site
from bklva.errors import BklvaError
from fuzz import no_hang
from test_rise_mockspot import GOAL, TYPES, write_mock_env

SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30), st.floats(allow_nan=True),
                    st.text(max_size=30), st.sampled_from(["0", "4", "robot", "red_block", "target", "..", "../x",
                                                           "On(red_block:movable_object, table:immovable_object)",
                                                           "Holding(robot, red_block)", "cam1.view0_rgb.jpg"]))
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=12) | SCALARS.filter(
                                                           lambda x: isinstance(x, (str, int)) and not isinstance(
                                                               x, bool)), inner, max_size=4)), max_leaves=12)
YAML_BITS = st.lists(st.sampled_from(["&a", "*a", "[", "]", "{", "}", ":", "-", "\n", "  ", "!!binary", "!!python/object",
                                      "'", '"', "#", "|", ">", "?", ",", "%YAML 1.1", "---", "...", "\t", "\x00",
                                      "key", "1e400", "places", "cameras", "objects"]), max_size=40).map("".join)


@st.composite
def mutated(draw, doc):
    """``doc`` (parsed YAML/JSON) with one node replaced by generated data, or deleted."""
    doc = json.loads(json.dumps(doc))  # a deep copy
    node, path = doc, []
    for _ in range(draw(st.integers(0, 6))):
        if isinstance(node, dict) and node:
            key = draw(st.sampled_from(sorted(node, key=str)))
        elif isinstance(node, list) and node:
            key = draw(st.integers(0, len(node) - 1))
        else:
            break
        path.append((node, key))
        node = node[key]
    if not path:
        return draw(VALUES)
    parent, key = path[-1]
    if isinstance(parent, dict) and draw(st.booleans()) and draw(st.booleans()):
        del parent[key]
    else:
        parent[key] = draw(VALUES)
    return doc


def _dump_any(value) -> str:
    try:
        return yaml.safe_dump(value, sort_keys=False)
    except yaml.YAMLError:
        return repr(value)


def _one_line(e: BklvaError) -> None:
    """One line; or the check's own list (its first line says so, each problem then on its line)."""
    text = str(e)
    lines = text.splitlines()
    assert lines and len(text) < 5000, text[:300]
    assert len(lines) == 1 or "not a valid RISE dataset" in lines[0], text[:300]


@pytest.fixture(scope="module")
def published():
    base = Path(tempfile.mkdtemp(prefix="bklva-fuzz-ref-"))
    write_mock_env(base / "ref")
    yield base / "ref"
    shutil.rmtree(base, ignore_errors=True)


PUBLISHED_FILES = ["transition_system.yaml", "state_info/0/state_metadata.yaml", "state_info/2/state_metadata.yaml",
                   "state_info/1/image_metadata.yaml", "state_info/4/image_metadata.yaml"]


def _import(src: Path, goal: str = GOAL) -> None:
    out = Path(tempfile.mkdtemp(prefix="bklva-fuzz-out-"))
    try:
        with no_hang():
            import_reference(src, out / "ds", goal_pddl=goal, types=TYPES)
    except BklvaError as e:
        _one_line(e)
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _copy(src: Path) -> Path:
    work = Path(tempfile.mkdtemp(prefix="bklva-fuzz-"))
    shutil.copytree(src, work / src.name)
    return work / src.name


@given(data=st.data(), rel=st.sampled_from(PUBLISHED_FILES))
def test_published_layout_reader(published, data, rel):
    src = _copy(published)
    try:
        doc = yaml.safe_load((published / rel).read_text())
        choice = data.draw(st.integers(0, 9))
        if choice == 0:
            (src / rel).write_bytes(data.draw(st.binary(max_size=200)))
        elif choice == 1:
            (src / rel).write_text(data.draw(YAML_BITS))
        else:
            (src / rel).write_text(_dump_any(data.draw(mutated(doc))))
        _import(src)
    finally:
        shutil.rmtree(src.parent, ignore_errors=True)


@pytest.fixture(scope="module")
def legacy():
    from test_rise_reference import _reference

    base = Path(tempfile.mkdtemp(prefix="bklva-fuzz-legacy-"))
    _reference(base / "ref", with_ts_transitions=True)
    yield base / "ref"
    shutil.rmtree(base, ignore_errors=True)


@given(data=st.data(), rel=st.sampled_from(["graph.json", "transition_system.json"]))
def test_graph_json_layout_reader(legacy, data, rel):
    src = _copy(legacy)
    try:
        doc = json.loads((legacy / rel).read_text())
        if data.draw(st.integers(0, 5)) == 0:
            (src / rel).write_bytes(data.draw(st.binary(max_size=200)))
        else:
            (src / rel).write_text(json.dumps(data.draw(mutated(doc))))
        _import(src, "(inside block1 target)")
    finally:
        shutil.rmtree(src.parent, ignore_errors=True)


@pytest.fixture(scope="module")
def imported(published):
    base = Path(tempfile.mkdtemp(prefix="bklva-fuzz-rise-"))
    import_reference(published, base / "ds", goal_pddl=GOAL, types=TYPES)
    yield base / "ds"
    shutil.rmtree(base, ignore_errors=True)


@given(data=st.data())
def test_rise_index_reader(imported, data):
    src = _copy(imported)
    try:
        doc = json.loads((imported / "rise.json").read_text())
        if data.draw(st.integers(0, 5)) == 0:
            (src / "rise.json").write_bytes(data.draw(st.binary(max_size=200)))
        else:
            (src / "rise.json").write_text(json.dumps(data.draw(mutated(doc))))
        try:
            with no_hang():
                load_rise(src)
        except BklvaError as e:
            _one_line(e)
    finally:
        shutil.rmtree(src.parent, ignore_errors=True)


SITE = {"places": {"start": [0.5, -1.0, 1.57], "door": {"x": 2, "y": 0}},
        "objects": {"box1": {"type": "receptacle", "position": [1.0, 1.0, 0.0], "size": [0.5, 0.4, 0.3]}},
        "cameras": [{"name": "hand", "color": "hand_color_image", "depth": None}],
        "limits": {"walk": 12}, "standoff": 0.9, "start": "start", "frame": "start"}


@given(data=st.data())
def test_spot_site_reader(tmp_path_factory, data):
    f = tmp_path_factory.mktemp("site") / "site.yaml"
    choice = data.draw(st.integers(0, 5))
    if choice == 0:
        f.write_bytes(data.draw(st.binary(max_size=300)))
    elif choice == 1:
        f.write_text(data.draw(YAML_BITS))
    else:
        f.write_text(_dump_any(data.draw(mutated(SITE))))
    try:
        with no_hang():
            load_site(f)
    except BklvaError as e:
        _one_line(e)
