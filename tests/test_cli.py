"""The command line as a user meets it: output rows, JSON records, exit codes, clear errors."""

from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace

from bklva.evaluation.verify import verify_run
from bklva.pddl.ground import ground
from bklva.pddl.model import Atom
from bklva.pddl.reader import load_task
from conftest import write


def bklva(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "bklva.cli", *map(str, args)], capture_output=True, text=True, cwd=cwd)


def test_contingent_rows_and_json_replay(fetch_paths, tmp_path):
    out = tmp_path / "runs.json"
    r = bklva("contingent", *fetch_paths, "--json", out)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[1].split() == ["world", "solved", "actions", "sensing", "calls", "plan_s", "wall_s"]
    assert lines[-2].split()[:2] == ["all", "4/4"]
    doc = json.loads(out.read_text())
    assert doc["summary"]["solved"] == 4 and len(doc["runs"]) == 4
    task, _ = load_task(*fetch_paths)
    g = ground(task)
    for run in doc["runs"]:
        world = frozenset(Atom(s[1:-1].split()[0], tuple(s[1:-1].split()[1:])) for s in run["hidden"])
        steps = [SimpleNamespace(action=a["action"], value=a.get("value")) for a in run["actions"]]
        assert verify_run(g, world, steps).ok
        assert sum("observe" in a for a in run["actions"]) == run["sensing"]


def test_sampled_worlds_when_none_are_given(fetch_paths, tmp_path):
    text = fetch_paths[1].read_text().split("(:hidden")[0] + ")"
    p = write(tmp_path, "p.pddl", text)
    r = bklva("contingent", fetch_paths[0], p, "--runs", 3, "--seed", 4)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-1].split()[:2] == ["all", "3/3"]


def test_unsolved_run_exits_1(fetch_paths):
    r = bklva("contingent", *fetch_paths, "--max-steps", 3)
    assert r.returncode == 1
    assert "not solved: step limit" in r.stderr


def test_bad_input_is_one_clear_message(fetch_paths, tmp_path):
    bad = write(tmp_path, "p.pddl", fetch_paths[1].read_text().replace("(at hall)", "(at hal)"))
    r = bklva("contingent", fetch_paths[0], bad)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [
        f"bklva: error: {bad}:8: unknown object 'hal' in (at hal) (did you mean 'hall'?)"
    ]


def test_missing_file_and_bad_flag(fetch_paths, tmp_path):
    r = bklva("contingent", tmp_path / "none.pddl", fetch_paths[1])
    assert r.returncode == 2 and "no such file" in r.stderr and "Traceback" not in r.stderr
    r = bklva("contingent", *fetch_paths, "--runs", 0)
    assert r.returncode == 2 and "--runs must be at least 1" in r.stderr


def test_an_unknown_alias_is_bad_input_before_any_run(fetch_paths):
    r = bklva("contingent", *fetch_paths, "--runs", 1, "--alias", "no-such-alias")
    assert r.returncode == 2 and "Traceback" not in r.stderr and r.stdout == ""
    assert r.stderr.startswith("bklva: error: unknown Fast Downward alias 'no-such-alias'; known: lama,")


def test_planner_failure_is_reported_not_raised(fetch_paths):
    # 4 MB cannot hold the search: every call fails, and the world is reported unsolved.
    r = bklva("contingent", *fetch_paths, "--runs", 1, "--planner-memory", 4)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "bklva: world 0 not solved: no plan from the current belief" in r.stderr


def test_compile_writes_pddl(fetch_paths, tmp_path):
    r = bklva("compile", *fetch_paths, "--out", tmp_path / "k")
    assert r.returncode == 0, r.stderr
    assert "(:action a_move_hall_kitchen" in (tmp_path / "k" / "domain.pddl").read_text()


def test_tasks_lists_every_task():
    r = bklva("tasks")
    assert r.returncode == 0
    for name in ("cup-pick-place", "drawer-cleaning", "empty-cup-removal", "sort-weight"):
        assert f"{name}\n" in r.stdout


def test_run_shows_steps_and_records(tmp_path):
    r = bklva("run", "drawer-cleaning", "--out", tmp_path / "run", "--json", tmp_path / "s.json")
    assert r.returncode == 0, r.stderr
    assert "discovered: block1, block2" in r.stdout and "replan: new objects block1, block2" in r.stdout
    lines = r.stdout.strip().splitlines()
    assert lines[-3].startswith("success: goal known to hold; steps 9, optimal 9, SPL 1.00")
    assert lines[-2:] == [f"episode recorded in {tmp_path / 'run'}", f"summary written to {tmp_path / 's.json'}"]
    assert json.loads((tmp_path / "s.json").read_text())["spl"] == 1.0
    assert sorted(p.name for p in (tmp_path / "run" / "images").iterdir())[:2] == ["step000_body.png", "step000_hand.png"]


def test_run_bad_input(tmp_path):
    r = bklva("run", "drawer-cleanin")
    assert r.returncode == 2 and "did you mean 'drawer-cleaning'" in r.stderr and "Traceback" not in r.stderr
    r = bklva("run", "drawer-cleaning", "--size", "drawers=x")
    assert r.returncode == 2 and "not an integer" in r.stderr
    r = bklva("run", "drawer-cleaning", "--noise-wrong", "1.5")
    assert r.returncode == 2 and "probability" in r.stderr


def test_rise_export_check_and_run(tmp_path):
    d = tmp_path / "rise"
    r = bklva("rise", "export", "empty-cup-removal", d, "--max-states", 20, "--no-depth")
    assert r.returncode == 0, r.stderr
    assert bklva("rise", "check", d).returncode == 0
    r = bklva("run", "--rise", d, "--quiet")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("success: goal known to hold; steps 7, optimal 7")
    (d / "rise.json").write_text((d / "rise.json").read_text().replace('"initial": "s0000"', '"initial": "s9999"'))
    r = bklva("rise", "check", d)
    assert r.returncode == 2 and "s9999" in r.stderr


def test_python_dash_m_bklva_runs_the_command_line():
    done = subprocess.run([sys.executable, "-m", "bklva", "--version"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("bklva ")
