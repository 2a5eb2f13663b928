"""Closed-loop runs on every CLG instance, a few hidden worlds each (all of them: benchmarks/clg.py)."""

from __future__ import annotations

import pytest

from bklva.evaluation.contingent import run_contingent
from bklva.pddl.reader import load_task
from conftest import clg_instances, hidden_file, instance_id, needs_clg

WORLDS_PER_INSTANCE = 3


@needs_clg
@pytest.mark.slow  # one closed-loop sweep per benchmark instance: `-m "not slow"` leaves them out
@pytest.mark.parametrize("inst", clg_instances(), ids=instance_id)
def test_clg_instance_solved_without_illegal_steps(inst):
    task, _ = load_task(inst / "d.pddl", inst / "p.pddl", hidden_file(inst))
    records = run_contingent(task, runs=WORLDS_PER_INSTANCE, seed=1)
    assert records
    for r in records:
        assert r.verified == "ok", f"world {r.world}: {r.verified}"
        assert r.solved, f"world {r.world}: {r.reason}"


@needs_clg
def test_k_translation_alone_cannot_localize():
    """The K-replanner's translation loses the position in localize; the tagged one is needed."""
    from bklva.agent.contingent import AgentConfig

    inst = next(p for p in clg_instances() if p.name == "localize3")
    task, _ = load_task(inst / "d.pddl", inst / "p.pddl")
    (k_only,) = run_contingent(task, agent=AgentConfig(translation="k"))
    assert not k_only.solved and "unsolvable" in k_only.reason
    (auto,) = run_contingent(task)
    assert auto.solved and any(c["translation"] == "tagged" for c in auto.calls)


@needs_clg
def test_benchmark_script_before_after_and_page_from(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).parent.parent / "benchmarks" / "clg.py"
    out, js = tmp_path / "b.md", tmp_path / "b.json"
    proc = subprocess.run([sys.executable, str(script), "--only", "unix1", "--runs", "2", "--workers", "1", "--before",
                           "--out", str(out), "--json", str(js)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(js.read_text())
    (after,), (before,) = doc["instances"], doc["meta"]["before"]
    assert after["summary"]["solved"] == before["summary"]["solved"] == 2
    for r in (after, before):  # start-up is timed apart, part by part
        assert set(r["startup"]) == {"read", "ground", "belief"} and all(v >= 0 for v in r["startup"].values())
    assert len(doc["meta"]["loadavg"]["start"]) == 3
    page = out.read_text()
    assert "## Before and after" in page and "Runs' wall seconds summed" in page
    assert "start-up s: read | ground | belief" in page and "Load average" in page
    # against an earlier run's file: the same worlds, so no world has more actions
    cmp_out = tmp_path / "cmp.md"
    proc = subprocess.run([sys.executable, str(script), "--only", "unix1", "--runs", "2", "--workers", "1",
                           "--out", str(cmp_out), "--previous", str(js)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "## Against the previous run" in cmp_out.read_text()
    assert "- Worlds with more actions than the previous run: none." in cmp_out.read_text()
    again = tmp_path / "again.md"
    proc = subprocess.run([sys.executable, str(script), "--page-from", str(js), "--out", str(again)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert again.read_text().split("## Before and after")[1] == page.split("## Before and after")[1]
