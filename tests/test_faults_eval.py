"""`bklva eval` faults: resuming with other settings, damaged result files, and a SIGKILL
in the middle of a parallel run (no episode lost or run twice, no worker left behind)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fault_harness import Sandbox


# `bklva` started as a terminal starts it, SIGINT at its default. A child inherits an ignored
# SIGINT from its parent, and something in the test process can leave SIGINT ignored for a
# moment: seen once in a full CI run, where both Ctrl-C tests' children ran their sweeps to the
# end, deaf to the signal (reproduced by ignoring SIGINT in the test process). The Ctrl-C tests
# check bklva's handling of Ctrl-C, not what the test process happens to pass on.
AS_FROM_A_TERMINAL = (sys.executable, "-c",
                      "import signal, runpy; signal.signal(signal.SIGINT, signal.default_int_handler); "
                      "runpy.run_module('bklva.cli', run_name='__main__', alter_sys=True)")

BASE = ("eval", "--tasks", "cup-pick-place", "--methods", "bklva", "--seeds", "1", "--no-progress", "--out", "ev")


@pytest.fixture
def box(tmp_path, capsys, monkeypatch):
    return Sandbox(tmp_path, capsys, monkeypatch)


def _rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


MISMATCH = [
    ("max-steps", ("--no-render", "--max-steps", "20"), ("--no-render", "--max-steps", "30"), "max_steps 20 (now 30)"),
    ("render", ("--no-render",), (), "render False (now True)"),
]


@pytest.mark.parametrize("case, first, second, match", MISMATCH, ids=[c[0] for c in MISMATCH])
def test_resume_with_other_settings_is_refused(box, case, first, second, match):
    assert box.run(*BASE, *first, allowed=("ev",)).code == 0
    before = (box.root / "ev" / "results.jsonl").read_text()
    box.expect_error(*BASE, *second, match=match)
    assert (box.root / "ev" / "results.jsonl").read_text() == before


def test_resume_with_the_same_settings_runs_only_what_is_missing(box):
    assert box.run(*BASE, "--no-render", allowed=("ev",)).code == 0
    r = box.run(*BASE[:-4], "2", "--no-progress", "--out", "ev", "--no-render", allowed=("ev",))
    assert r.code == 0
    rows = _rows(box.root / "ev" / "results.jsonl")
    assert sorted(x["seed"] for x in rows) == [0, 1]


def test_results_jsonl_that_is_a_folder(box):
    (box.root / "ev" / "results.jsonl").mkdir(parents=True)
    box.expect_error(*BASE, "--no-render", match="it is a folder")


def test_damaged_rows_run_again_and_a_cut_row_is_not_glued_to_the_next(box):
    assert box.run(*BASE, "--no-render", allowed=("ev",)).code == 0
    path = box.root / "ev" / "results.jsonl"
    good = path.read_text()
    path.write_text(good + "not json at all\n" + '{"key": "cup-pick-place__bklva__s1__n0", "ta')
    r = box.run(*BASE[:-4], "3", "--no-progress", "--out", "ev", "--no-render", allowed=("ev",))
    assert r.code == 0 and "skipped 2 bad line(s) (2, 3; line 2: " in r.err
    lines = path.read_text().splitlines()
    parsed = []
    for line in lines:
        try:
            parsed.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    assert len(lines) - len(parsed) == 2  # the two damaged lines, each still on its own line
    assert sorted(x["seed"] for x in parsed) == [0, 1, 2]


def _children(pid: int) -> set[int]:
    out = set()
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.add(int(entry))
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigkill_mid_run_loses_nothing_and_leaves_no_worker(tmp_path):
    out = tmp_path / "ev"
    cmd = [sys.executable, "-m", "bklva.cli", "eval", "--tasks", "sort-weight", "--methods", "bklva", "--seeds", "6",
           "--workers", "2", "--out", str(out), "--no-render", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    results = out / "results.jsonl"
    deadline = time.time() + 600  # only a hang waits this long
    workers: set[int] = set()
    while time.time() < deadline and proc.poll() is None and (not results.exists() or len(_rows(results)) < 1):
        workers |= _children(proc.pid)
        time.sleep(0.05)
    workers |= _children(proc.pid)
    assert workers, "the evaluation started no worker processes"
    proc.send_signal(signal.SIGKILL)  # the parent only, as a crash or the OOM killer would
    proc.wait()
    gone_by = time.time() + 60
    while time.time() < gone_by and any(_alive(w) for w in workers):
        time.sleep(0.1)
    assert not [w for w in workers if _alive(w)], "workers outlived their evaluation"
    before = _rows(results)
    assert 1 <= len(before) < 6
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    after = _rows(results)
    keys = [x["key"] for x in after]
    assert len(keys) == len(set(keys)) == 6  # nothing lost, nothing run twice
    assert keys[:len(before)] == [x["key"] for x in before]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_die_at_once_with_their_evaluation_mid_episode(tmp_path):
    # Episodes of several seconds each (four drawers; the optimum search is most of it): a
    # worker that outlived its parent would still be running one when we look.
    script = ("import sys; from bklva.app.runner import EvalConfig, run_eval; "
              "run_eval(EvalConfig(tasks=('drawer-cleaning',), methods=('bklva',), seeds=4, workers=2, "
              f"out={str(tmp_path / 'ev')!r}, render=False, sizes={{'drawer-cleaning': {{'drawers': 4}}}}), "
              "progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 600
    workers: set[int] = set()
    while time.time() < deadline and len(workers) < 2:
        workers |= _children(proc.pid)
        time.sleep(0.05)
    assert len(workers) == 2, "the evaluation started no worker processes"
    time.sleep(1.0)  # both are now inside an episode
    assert all(_alive(w) for w in workers)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    gone_by = time.time() + 5  # a worker that went on would run its episode for longer
    while time.time() < gone_by and any(_alive(w) for w in workers):
        time.sleep(0.05)
    assert not [w for w in workers if _alive(w)], "workers went on with their episodes after the evaluation died"


OUTPUT_IN_THE_WAY = [
    ("plots-is-a-file", "ev/plots", "file", "cannot create the plots folder"),
    ("summary-is-a-fifo", "ev/summary.md", "fifo", "not a regular file"),
    ("plot-is-a-folder", "ev/plots/tasks.png", "dir", "cannot write plot tasks.png: it is a folder"),
    ("results-json-is-a-folder", "ev/results.json", "dir", "cannot write results.json: it is a folder"),
]


@pytest.mark.parametrize("case, where, kind, match", OUTPUT_IN_THE_WAY, ids=[c[0] for c in OUTPUT_IN_THE_WAY])
def test_an_output_in_the_way_is_one_line_and_the_episodes_stay(box, case, where, kind, match):
    p = box.root / where
    p.parent.mkdir(parents=True, exist_ok=True)
    if kind == "file":
        p.write_text("in the way")
    elif kind == "dir":
        p.mkdir()
    elif kind == "fifo":
        os.mkfifo(p)
    else:
        os.symlink("/dev/null", p)
    box.expect_error(*BASE, "--no-render", match=match, allowed=("ev/results.jsonl", "ev/episodes", "ev/results.json",
                                                                  "ev/results.csv", "ev/summary.md", "ev/summary.json"))
    assert len(_rows(box.root / "ev" / "results.jsonl")) == 1  # the episode itself is recorded


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_stops_the_evaluation_and_its_workers(tmp_path):
    out = tmp_path / "ev"
    cmd = [*AS_FROM_A_TERMINAL, "eval", "--tasks", "sort-weight", "--methods", "bklva", "--seeds", "200",
           "--workers", "2", "--out", str(out), "--no-render", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    results = out / "results.jsonl"
    deadline = time.time() + 600
    workers: set[int] = set()
    while time.time() < deadline and proc.poll() is None and (not results.exists() or len(_rows(results)) < 2):
        workers |= _children(proc.pid)
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130 and err.strip() == "bklva: interrupted", err
    time.sleep(0.5)
    assert workers and not [w for w in workers if _alive(w)]
    rows = _rows(results)
    assert 2 <= len(rows) < 200 and len({r["key"] for r in rows}) == len(rows)


# ---------------------------------------------------------------- rows that are not whole results

KEY0 = "cup-pick-place__bklva__s0__n0"
WHOLE = {"key": KEY0, "task": "cup-pick-place", "method": "bklva", "seed": 0, "noise_wrong": 0.0, "success": True,
         "reason": "goal known", "executed": 5, "spl": 1.0, "optimal": 5}
GARBAGE_ROWS = [
    ("success-text", {"success": "yes"}, "field 'success' should be true or false"),
    ("spl-text", {"spl": "high"}, "field 'spl' should be a number"),
    ("spl-above-one", {"spl": 7}, "field 'spl' should be a number in [0, 1]"),
    ("seed-negative", {"seed": -1}, "field 'seed' should be a whole number"),
    ("executed-missing", {"executed": None}, "field 'executed' is missing"),
    ("rate-out-of-range", {"noise_wrong": 5}, "field 'noise_wrong' should be a probability"),
    ("key-of-another-episode", {"seed": 3}, "is not that of its task, method, seed and rate"),
    ("settings-not-an-object", {"settings": [1, 2]}, "field 'settings' should be an object"),
    ("deep-nesting", {"settings": json.loads("[" * 90 + "]" * 90)}, "field 'settings' should be an object"),
]


@pytest.mark.parametrize("case, change, match", GARBAGE_ROWS, ids=[c[0] for c in GARBAGE_ROWS])
def test_a_row_with_the_right_key_and_garbage_fields_is_not_done(box, case, change, match):
    row = {**WHOLE, **change}
    row = {k: v for k, v in row.items() if v is not None}
    box.write("ev/results.jsonl", json.dumps(row) + "\n")
    r = box.run(*BASE, "--no-render", allowed=("ev",))
    assert r.code == 0, r.err
    assert "results.jsonl: skipped 1 bad line(s) (1; line 1: " in r.err and match in r.err, r.err
    rows = _rows(box.root / "ev" / "results.jsonl")
    assert len(rows) == 2 and rows[1]["key"] == KEY0 and isinstance(rows[1]["success"], bool)  # it ran again
    assert len(json.loads((box.root / "ev" / "results.json").read_text())) == 1


def test_a_row_nested_past_the_limit_is_one_bad_line(box):
    box.write("ev/results.jsonl", '{"key": "x", "a": ' + "[" * 100_000 + "]" * 100_000 + "}\n")
    r = box.run(*BASE, "--no-render", allowed=("ev",))
    assert r.code == 0 and "nested more than 100 deep" in r.err, r.err


# ---------------------------------------------------------------- the evaluation folder: one writer, no links out

def test_a_second_evaluation_into_the_same_folder_is_refused(box):
    from bklva.outputs import folder_lock

    (box.root / "ev").mkdir()
    with folder_lock(box.root / "ev"):  # what a first 'bklva eval --out ev' holds while it runs
        box.expect_error(*BASE, "--no-render", match="another bklva is writing into this folder")
    assert list((box.root / "ev").iterdir()) == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="flock between processes")
def test_two_evaluations_at_once_run_each_episode_once(tmp_path):
    cmd = [sys.executable, "-m", "bklva.cli", *BASE[:-1], str(tmp_path / "ev"), "--no-render"]
    first = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not (tmp_path / "ev" / "results.jsonl").exists() and first.poll() is None:
        time.sleep(0.02)
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    first.communicate(timeout=300)
    assert first.returncode == 0
    if second.returncode == 2:  # it came while the first ran
        assert second.stderr.strip().endswith("another bklva is writing into this folder now; wait for it to end, "
                                              "or choose another folder"), second.stderr
    else:  # the first had ended already: the second resumed, with nothing left to run
        assert second.returncode == 0
    assert len(_rows(tmp_path / "ev" / "results.jsonl")) == 1


LINKS_OUT = ["results.jsonl", "summary.md", "results.json", "results.csv", "summary.json", "plots", "episodes"]


@pytest.mark.parametrize("name", LINKS_OUT)
def test_a_link_in_the_evaluation_folder_is_never_written_through(box, name):
    box.write("outside/keep.txt", "the user's")
    target = box.root / "outside" / ("dir" if name in ("plots", "episodes") else name)
    if name in ("plots", "episodes"):
        target.mkdir()
    else:
        target.write_text("not bklva's")
    (box.root / "ev").mkdir()
    os.symlink(target, box.root / "ev" / name)
    box.expect_error(*BASE, "--no-render", match="symbolic link")
    assert (target.read_text() == "not bklva's") if target.is_file() else list(target.iterdir()) == []


def test_an_evaluation_never_writes_into_a_folder_of_other_files(box):
    box.write("mine/summary.md", "my own notes")
    box.write("mine/thesis.tex", "my thesis")
    box.expect_error(*BASE[:-1], "mine", "--no-render", match="not an earlier evaluation")


def test_rates_that_print_alike_get_keys_of_their_own(box):
    from bklva.app.runner import episode_key

    assert episode_key("t", "m", 0, 0.1) == "t__m__s0__n0.1"  # keys written before stay the same
    assert episode_key("t", "m", 0, 0.0) == "t__m__s0__n0"
    assert episode_key("t", "m", 0, 0.1000001) == "t__m__s0__n0.1000001"
    r = box.run(*BASE, "--no-render", "--noise-wrong", "0.1,0.1000001", allowed=("ev",))
    assert r.code == 0, r.err
    keys = [x["key"] for x in _rows(box.root / "ev" / "results.jsonl")]
    assert sorted(keys) == ["cup-pick-place__bklva__s0__n0.1", "cup-pick-place__bklva__s0__n0.1000001"]


def test_a_full_disk_under_an_evaluation_is_one_line(box, monkeypatch):
    import errno

    import bklva.app.runner as runner

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(runner.os, "fsync", full)
    box.expect_error(*BASE, "--no-render", match="cannot write the results: No space left on device",
                     allowed=("ev",))
