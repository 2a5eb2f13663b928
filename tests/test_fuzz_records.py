"""Property-based fuzzing of bklva's record readers and its bounded JSON and YAML readers.

For every generated input each reader gives a result or one BklvaError - never another
exception, never a hang (``no_hang`` bounds each example by a limit only a hang reaches).
The examples' number is the profile's (tests/conftest.py: seeded and small in CI,
``--hypothesis-profile=long`` for more).
"""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bklva.app.runner import _done, episode_key
from bklva.errors import BklvaError
from bklva.evaluation.records import read_episode, result_row_problem
from bklva.outputs import MAX_JSON_DEPTH, json_depth, parse_json, parse_yaml, read_json_lines
from bklva.report import build_report
from bklva.report.records import load_episode, load_results
from fuzz import no_hang

# Any JSON value, nested a little; the records' own field names appear often, with any values.
FIELDS = ("type", "step", "key", "task", "method", "seed", "noise_wrong", "success", "spl", "executed", "optimal",
          "reason", "settings", "episode_dir", "answers", "belief", "known_true", "images", "replans", "model_calls",
          "sizes", "noise", "objects", "visible", "plan", "lucky", "looks_again", "perception")
SCALARS = st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=True, allow_infinity=True) \
    | st.text(max_size=12) | st.sampled_from(["episode", "initial", "step", "summary", "cup-pick-place", "bklva"])
JSON = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                    | st.dictionaries(st.sampled_from(FIELDS) | st.text(max_size=6), inner, max_size=6), max_leaves=30)
RECORD = st.dictionaries(st.sampled_from(FIELDS), JSON, max_size=10)
SLOW = settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _one_result_or_error(fn, *args):
    with no_hang():
        try:
            return fn(*args)
        except BklvaError as exc:
            assert str(exc) and "\n" not in str(exc).strip(), str(exc)  # one line
            return exc


def _jsonl(docs, cut: int | None = None) -> bytes:
    text = "".join(json.dumps(d) + "\n" for d in docs)
    return text.encode("utf-8")[:cut] if cut is not None else text.encode("utf-8")


@given(st.text(max_size=300) | st.binary(max_size=300).map(lambda b: b.decode("latin-1")))
def test_parse_json_of_any_text(text):
    _one_result_or_error(parse_json, text)


@given(st.integers(1, 3000), st.sampled_from(["[", "{\"a\":"]), st.booleans())
def test_parse_json_of_deep_nesting(depth, opener, closed):
    closer = "]" if opener == "[" else "}"
    text = opener * depth + "1" + (closer * depth if closed else "")
    out = _one_result_or_error(parse_json, text)
    if depth > MAX_JSON_DEPTH:
        assert isinstance(out, BklvaError)
    elif closed:
        assert not isinstance(out, BklvaError)


@given(JSON)
def test_json_depth_bounds_the_real_depth(value):
    def depth(v):
        if isinstance(v, list):
            return 1 + max((depth(x) for x in v), default=0)
        if isinstance(v, dict):
            return 1 + max((depth(x) for x in v.values()), default=0)
        return 0

    text = json.dumps(value)
    assert json_depth(text) >= min(depth(value), MAX_JSON_DEPTH)


@given(st.text(max_size=300))
def test_parse_yaml_of_any_text(text):
    pytest.importorskip("yaml")
    _one_result_or_error(parse_yaml, text)


@given(st.integers(2, 12), st.integers(2, 12))
def test_parse_yaml_refuses_alias_bombs_quickly(width, levels):
    pytest.importorskip("yaml")
    lines = ["a0: &a0 [" + ", ".join(["x"] * width) + "]"]
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]")
    out = _one_result_or_error(parse_yaml, "\n".join(lines))
    if width ** levels > 200_000:
        assert isinstance(out, BklvaError) and "expands to more than" in str(out)


@SLOW
@given(st.lists(RECORD, max_size=6), st.none() | st.integers(0, 400), st.binary(max_size=20))
def test_episode_records_read_or_refuse(tmp_path_factory, docs, cut, junk):
    folder = tmp_path_factory.mktemp("ep")
    (folder / "episode.jsonl").write_bytes(_jsonl(docs, cut) + (junk if cut is None else b""))
    _one_result_or_error(read_episode, folder)
    _one_result_or_error(load_episode, folder, [])


@settings(SLOW, max_examples=max(20, settings.default.max_examples // 5))  # a page is slower to render
@given(st.lists(RECORD, min_size=1, max_size=4), st.none() | st.integers(0, 300))
def test_the_report_of_any_episode_record_is_a_page_or_one_error(tmp_path_factory, docs, cut):
    folder = tmp_path_factory.mktemp("ep")
    (folder / "episode.jsonl").write_bytes(_jsonl(docs, cut))
    _one_result_or_error(build_report, folder)


def _row(**change):
    row = {"key": episode_key("cup-pick-place", "bklva", 0, 0.0), "task": "cup-pick-place", "method": "bklva",
           "seed": 0, "noise_wrong": 0.0, "success": True, "reason": "goal known", "executed": 3, "spl": 1.0,
           "optimal": 3}
    row.update(change)
    return row


@given(st.dictionaries(st.sampled_from(FIELDS), JSON, max_size=10), st.booleans())
def test_result_rows_are_whole_or_named_bad(change, whole):
    row = _row(**change) if whole else change
    why = result_row_problem(row)
    if why is None:  # what the tables read has the kind they need
        assert isinstance(row["success"], bool) and isinstance(row["reason"], str)
        assert row["spl"] is None or (not isinstance(row["spl"], bool) and 0 <= row["spl"] <= 1)
        assert isinstance(row["seed"], int) and math.isfinite(row["noise_wrong"])


@SLOW
@given(st.lists(st.builds(_row) | RECORD | st.dictionaries(st.sampled_from(FIELDS), JSON, max_size=10), max_size=6),
       st.none() | st.integers(0, 500), st.binary(max_size=30))
def test_a_results_file_of_anything_resumes_with_whole_rows_only(tmp_path_factory, capsys, rows, cut, junk):
    path = tmp_path_factory.mktemp("ev") / "results.jsonl"
    path.write_bytes(_jsonl(rows, cut) + junk)
    done = _one_result_or_error(_done, path)
    if not isinstance(done, BklvaError):
        for key, row in done.items():
            assert result_row_problem(row) is None and key == row["key"]
    capsys.readouterr()
    folder = path.parent
    _one_result_or_error(load_results, folder, [])


@SLOW
@given(st.binary(max_size=400))
def test_json_lines_of_any_bytes(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("j") / "x.jsonl"
    path.write_bytes(data)
    out = _one_result_or_error(lambda p: list(read_json_lines(p)), path)
    if not isinstance(out, BklvaError):
        for _, _, value in out:
            assert isinstance(value, BklvaError) or value is None or isinstance(value, (dict, list, str, int, float))


@given(st.sampled_from(sorted(__import__("bklva.limits", fromlist=["RANGES"]).RANGES)),
       st.floats(allow_nan=True, allow_infinity=True) | st.integers(-2**80, 2**80) | st.booleans() | st.text(max_size=4)
       | st.none())
def test_every_range_accepts_only_finite_numbers_inside_it(key, value):
    from bklva.limits import RANGES, OptionError, check_value

    r = RANGES[key]
    try:
        check_value(key, value)
    except OptionError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(f"--{key.replace('_', '-')} must be")
        return
    assert not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
    assert r.least <= value <= r.most and (r.kind == "real" or isinstance(value, int))
