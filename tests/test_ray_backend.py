"""``bklva eval --backend ray``: the same sweep on Ray as on the local pool, resumable across
backends, with lost workers retried and model requests paced across workers.

One local Ray (two CPUs, a small object store, no dashboard) serves every test of this module.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

try:
    import ray
except ImportError:  # the 'ray' extra is not installed
    ray = None

pytestmark = pytest.mark.skipif(ray is None, reason="ray is not installed: pip install 'bklva[ray]'")

from bklva.app.backends import LocalBackend, RayBackend  # noqa: E402
from bklva.app.runner import FAULT_EXIT_ENV, EvalConfig, run_eval  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import test_rate_limit  # noqa: E402
from fake_openai import FakeOpenAI  # noqa: E402
from test_rate_limit import _paced_sends  # noqa: E402


# `bklva` started as a terminal starts it, SIGINT at its default. A child inherits an ignored
# SIGINT from its parent, and something in the test process can leave SIGINT ignored for a
# moment: seen once in a full CI run, where both Ctrl-C tests' children ran their sweeps to the
# end, deaf to the signal (reproduced by ignoring SIGINT in the test process). The Ctrl-C tests
# check bklva's handling of Ctrl-C, not what the test process happens to pass on.
AS_FROM_A_TERMINAL = (sys.executable, "-c",
                      "import signal, runpy; signal.signal(signal.SIGINT, signal.default_int_handler); "
                      "runpy.run_module('bklva.cli', run_name='__main__', alter_sys=True)")

SWEEP = EvalConfig(tasks=("cup-pick-place", "drawer-cleaning"), methods=("bklva", "random"), seeds=2, render=False,
                   workers=2, out="unset")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    faults = tmp_path_factory.mktemp("faults")
    old = os.environ.get(FAULT_EXIT_ENV)
    os.environ[FAULT_EXIT_ENV] = str(faults)  # the workers Ray starts inherit it
    ray.init(num_cpus=2, object_store_memory=100 * 1024 * 1024, include_dashboard=False, log_to_driver=False,
             logging_level="ERROR")
    try:
        yield {"address": ray.get_runtime_context().gcs_address, "faults": faults}
    finally:
        ray.shutdown()
        if old is None:
            os.environ.pop(FAULT_EXIT_ENV, None)
        else:
            os.environ[FAULT_EXIT_ENV] = old


@pytest.fixture(autouse=True)
def own_fault_markers(request):
    """Each test's fault markers are its own: the module's one Ray reads them from one folder (its
    workers inherit the folder when Ray starts), so it is emptied before and after every test. A
    marker a failed test left behind once made the next test sleep for an hour."""
    if "cluster" not in request.fixturenames:
        yield
        return
    faults = request.getfixturevalue("cluster")["faults"]
    for p in faults.iterdir():
        p.unlink()
    yield
    for p in faults.iterdir():
        p.unlink()


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _outcome(row: dict) -> tuple:
    return row["success"], row["spl"], row["executed"], row["optimal"], row["reason"]


@pytest.fixture(scope="module")
def local_rows(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "ev"
    rows = run_eval(replace(SWEEP, out=str(out)), progress=False, backend=LocalBackend(2))
    return {r["key"]: r for r in rows}, out


def test_ray_gives_the_local_backends_results(cluster, local_rows, tmp_path):
    local, local_out = local_rows
    out = tmp_path / "ev"
    rows = run_eval(replace(SWEEP, out=str(out)), progress=False, backend=RayBackend(workers=2))
    assert len(rows) == len(local) == 8
    assert {r["key"]: _outcome(r) for r in rows} == {k: _outcome(r) for k, r in local.items()}
    assert any(r["success"] for r in rows) and not all(r["success"] for r in rows)  # both methods ran for real
    assert (out / "summary.md").read_text() == (local_out / "summary.md").read_text()
    # Every episode's record came back from its worker to the driver's --out, file for file.
    for r in rows:
        ours, theirs = out / r["episode_dir"], local_out / r["episode_dir"]
        assert sorted(p.name for p in ours.iterdir()) == sorted(p.name for p in theirs.iterdir())
        steps = [json.loads(line) for line in (ours / "episode.jsonl").read_text().splitlines()]
        assert [s.get("action") for s in steps] == [
            json.loads(line).get("action") for line in (theirs / "episode.jsonl").read_text().splitlines()]
    assert not [p for p in (out / "episodes").iterdir() if p.name.startswith(".")]
    # One line per episode, written by the driver.
    assert sorted(r["key"] for r in _lines(out / "results.jsonl")) == sorted(local)


def test_a_lost_worker_is_retried_and_the_table_is_complete(cluster, local_rows, tmp_path, capsys):
    local, _ = local_rows
    key = "drawer-cleaning__bklva__s1__n0"
    marker = cluster["faults"] / f"{key}.exit"
    marker.touch()  # the first run of this episode kills its worker process
    out = tmp_path / "ev"
    rows = run_eval(replace(SWEEP, out=str(out)), progress=False, backend=RayBackend(workers=2, attempts=2))
    assert not marker.exists()  # the episode did start, and its worker died
    assert {r["key"]: _outcome(r) for r in rows} == {k: _outcome(r) for k, r in local.items()}
    err = capsys.readouterr().err
    assert f"episode {key}: run 1 failed (the worker was lost" in err
    assert len(_lines(out / "results.jsonl")) == 8


def test_an_episode_that_fails_every_attempt_is_an_error_row_with_its_reason(cluster, tmp_path):
    key = "cup-pick-place__bklva__s0__n0"
    (cluster["faults"] / f"{key}.exit").touch()
    cfg = EvalConfig(tasks=("cup-pick-place",), methods=("bklva",), seeds=2, render=False, out=str(tmp_path / "ev"))
    rows = {r["key"]: r for r in run_eval(cfg, progress=False, backend=RayBackend(workers=2, attempts=1))}
    assert rows[key]["success"] is False and rows[key]["episode_dir"] is None
    assert rows[key]["reason"].startswith("error: the worker was lost (")
    assert rows[key]["reason"].endswith("(attempt 1 of 1)")
    assert rows["cup-pick-place__bklva__s1__n0"]["success"] is True


def test_a_hung_episode_is_stopped_at_its_timeout_and_run_again(cluster, tmp_path, capsys):
    key = "cup-pick-place__bklva__s1__n0"
    (cluster["faults"] / f"{key}.hang").touch()  # its first run sleeps for an hour
    cfg = EvalConfig(tasks=("cup-pick-place",), methods=("bklva",), seeds=2, render=False, out=str(tmp_path / "ev"))
    t0 = time.monotonic()
    # The limit only has to catch the hang (an hour), not a normal episode on a loaded machine
    # (20 s once timed out a normal run there, before it used the marker).
    rows = run_eval(cfg, progress=False, backend=RayBackend(workers=2, attempts=2, timeout=120))
    assert time.monotonic() - t0 < 1800
    assert not (cluster["faults"] / f"{key}.hang").exists()  # the episode did start, and hung
    assert [r["success"] for r in rows] == [True, True], [r["reason"] for r in rows]
    assert f"episode {key}: run 1 failed (timed out after 120 s); running it again" in capsys.readouterr().err


def test_resume_after_killing_the_ray_driver_then_on_the_local_backend(cluster, tmp_path):
    out = tmp_path / "ev"
    args = ["eval", "--tasks", "sort-weight", "--methods", "bklva", "--seeds", "6", "--out", str(out), "--no-render",
            "--no-progress"]
    proc = subprocess.Popen([sys.executable, "-m", "bklva.cli", *args, "--backend", "ray", "--ray-address",
                             cluster["address"], "--workers", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    results = out / "results.jsonl"
    deadline = time.time() + 600  # only a hang waits this long
    while time.time() < deadline and proc.poll() is None and (
            not results.exists() or len(results.read_text().splitlines()) < 2):
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    _, err = proc.communicate()
    before = _lines(results)
    assert 2 <= len(before) < 6, err.decode()[-2000:]
    r = subprocess.run([sys.executable, "-m", "bklva.cli", *args, "--backend", "local", "--workers", "2"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    after = _lines(results)
    assert sorted(x["seed"] for x in after) == list(range(6))  # nothing lost, nothing run twice
    assert [x["key"] for x in after[:len(before)]] == [x["key"] for x in before]
    assert all((out / x["episode_dir"] / "episode.jsonl").exists() for x in after)


def test_a_sweep_begun_locally_finishes_on_ray(cluster, local_rows, tmp_path):
    local, _ = local_rows
    out = tmp_path / "ev"
    first = run_eval(replace(SWEEP, out=str(out), seeds=1), progress=False, backend=LocalBackend(2))
    rows = run_eval(replace(SWEEP, out=str(out)), progress=False, backend=RayBackend(workers=2))
    lines = _lines(out / "results.jsonl")
    assert sorted(x["key"] for x in lines[:len(first)]) == sorted(x["key"] for x in first)  # kept, in front
    assert sorted(x["key"] for x in lines) == sorted(local)  # each episode once
    assert {r["key"]: _outcome(r) for r in rows} == {k: _outcome(r) for k, r in local.items()}


def test_one_rate_limit_across_workers(cluster):
    ray.cloudpickle.register_pickle_by_value(test_rate_limit)  # Ray's workers need not import the tests
    with RayBackend(workers=2) as b:
        got = dict(b.map(_paced_sends, [(4,), (4,)], rate_per_minute=240))  # a slot every 0.25 s
    assert len({pid for pid, _ in got.values()}) == 2  # two worker processes asked
    sends = sorted(t for _, ts in got.values() for t in ts)
    gaps = [b - a for a, b in zip(sends, sends[1:])]
    assert min(gaps) > 0.2, gaps  # one schedule for both: no two requests in the same slot


def test_model_calls_are_cached_for_every_worker_and_summed_in_the_summary(cluster, tmp_path):
    cfg = EvalConfig(tasks=("cup-pick-place", "drawer-cleaning"), methods=("vlm-e2e",), seeds=2, render=False,
                     model="fake", cache_dir=str(tmp_path / "cache"), out=str(tmp_path / "a"))
    with FakeOpenAI("ok") as server:
        cfg = replace(cfg, base_url=server.base_url)
        rows = run_eval(cfg, progress=False, backend=RayBackend(workers=2))
        sent = server.requests
        total = json.loads((tmp_path / "a" / "summary.json").read_text())["model_calls"]
        assert sent > 0 and total["calls"] == sent == sum(r["model_calls"]["calls"] for r in rows)
        # Another sweep of the same episodes: every answer comes from the cache the workers wrote.
        again = run_eval(replace(cfg, out=str(tmp_path / "b")), progress=False, backend=RayBackend(workers=2))
        assert server.requests == sent
        total2 = json.loads((tmp_path / "b" / "summary.json").read_text())["model_calls"]
        assert total2["calls"] == 0 and total2["cache_hits"] == total["calls"] + total["cache_hits"]
        assert [_outcome(r) for r in again] == [_outcome(r) for r in rows]


def test_images_come_back_and_a_shared_out_is_written_by_the_workers(cluster, tmp_path):
    cfg = EvalConfig(tasks=("cup-pick-place",), methods=("bklva",), seeds=1, render=True, out=str(tmp_path / "local"))
    (local,) = run_eval(cfg, progress=False, backend=LocalBackend(1))
    files = sorted(str(p.relative_to(tmp_path / "local")) for p in (tmp_path / "local" / "episodes").rglob("*"))
    assert any(f.endswith(".png") for f in files)
    for name, backend in (("shipped", RayBackend(workers=1)), ("shared", RayBackend(workers=1, shared_out=True))):
        (row,) = run_eval(replace(cfg, out=str(tmp_path / name)), progress=False, backend=backend)
        assert _outcome(row) == _outcome(local)
        got = sorted(str(p.relative_to(tmp_path / name)) for p in (tmp_path / name / "episodes").rglob("*"))
        assert got == files, name


def test_ctrl_c_stops_a_ray_sweep_with_one_line_and_keeps_what_finished(cluster, tmp_path):
    out = tmp_path / "ev"
    proc = subprocess.Popen([*AS_FROM_A_TERMINAL, "eval", "--tasks", "sort-weight", "--methods", "bklva",
                             "--seeds", "20", "--out", str(out), "--no-render", "--no-progress", "--backend", "ray",
                             "--ray-address", cluster["address"], "--workers", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    results = out / "results.jsonl"
    deadline = time.time() + 600  # only a hang waits this long
    while time.time() < deadline and proc.poll() is None and (
            not results.exists() or len(results.read_text().splitlines()) < 1):
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    # Once, in a CI run on a loaded machine, this exited 1 with a Ray stack trace after the first
    # 2000 characters; the message keeps the start of the output, where bklva's own line is.
    assert proc.returncode == 130, err[:1500] + "\n[...]\n" + err[-500:]
    assert [line for line in err.splitlines() if line.strip()] == ["bklva: interrupted"]
    rows = _lines(results)
    assert 1 <= len(rows) < 20 and len({r["key"] for r in rows}) == len(rows)


def test_ctrl_c_during_a_hung_episode_gives_the_clusters_cpu_back(cluster, tmp_path):
    """Ctrl-C cancels nothing itself (see below): the driver's shutdown ends its tasks on the cluster."""
    key = "cup-pick-place__bklva__s0__n0"
    marker = cluster["faults"] / f"{key}.hang"
    marker.touch()  # the episode's first run sleeps for an hour
    cpus = ray.cluster_resources()["CPU"]
    proc = subprocess.Popen([*AS_FROM_A_TERMINAL, "eval", "--tasks", "cup-pick-place", "--methods", "bklva",
                             "--seeds", "1", "--out", str(tmp_path / "ev"), "--no-render", "--no-progress",
                             "--backend", "ray", "--ray-address", cluster["address"], "--workers", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.time() + 600  # only a hang waits this long
    while time.time() < deadline and proc.poll() is None and marker.exists():
        time.sleep(0.1)
    assert not marker.exists() and proc.poll() is None  # the episode started, and hangs
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err[:1500] + "\n[...]\n" + err[-500:]
    assert [line for line in err.splitlines() if line.strip()] == ["bklva: interrupted"]
    deadline = time.time() + 120
    while time.time() < deadline and ray.available_resources().get("CPU", 0) < cpus:
        time.sleep(0.2)
    assert ray.available_resources().get("CPU", 0) == cpus  # the hung worker was ended with its driver


class _FakeRay:
    """Just enough of Ray for RayBackend.map: each wait is interrupted by ``interrupt`` (a Ctrl-C,
    say), or with None the first call in flight ends."""

    def __init__(self, interrupt):
        self.interrupt, self.cancelled, self.killed = interrupt, [], []

    def remote(self, *a, **kw):
        return lambda fn: type("Task", (), {"remote": staticmethod(lambda *args: object())})

    def put(self, value):
        return value

    def wait(self, refs, num_returns, timeout):
        if self.interrupt is not None:
            raise self.interrupt
        return refs[:1], refs[1:]

    def get(self, ref, timeout):
        return "done"

    def cancel(self, ref, force):
        self.cancelled.append(ref)

    def kill(self, actor):
        self.killed.append(actor)


@pytest.mark.parametrize("interrupt", [KeyboardInterrupt(), RuntimeError("a Ray system error")], ids=["ctrl-c", "error"])
@pytest.mark.parametrize("ours", [True, False], ids=["its-own-ray", "a-ray-it-was-given"])
def test_an_interrupted_map_leaves_its_tasks_to_the_shutdown_of_a_ray_it_started(interrupt, ours):
    """Ray 2.61 aborts the driver (a failed RAY_CHECK: "Tried to complete task that was not
    pending") when ray.cancel meets a task whose reply is on its way back: an interrupted sweep
    on a Ray the backend connected to cancels nothing, and the shutdown ends its tasks. A Ray
    someone else connected to stays up, so there the backend cancels what it started."""
    b = RayBackend(workers=1)
    b._ray, b._started, b.slots = _FakeRay(interrupt), ours, 2
    with pytest.raises(type(interrupt)):
        list(b.map(print, [(1,), (2,), (3,)]))
    assert len(b._ray.cancelled) == (0 if ours else 2)


def test_a_map_stopped_early_on_its_own_ray_leaves_its_tasks_to_the_shutdown_or_the_next_map():
    b = RayBackend(workers=1)
    b._ray, b._started, b.slots = _FakeRay(None), True, 2
    calls = b.map(print, [(1,), (2,), (3,)])
    next(calls)  # one call ended, one runs, one waits
    calls.close()  # as when the caller's loop ends early, or a Ctrl-C lands in its body
    assert b._ray.cancelled == []
    b._ray.interrupt = KeyboardInterrupt()
    with pytest.raises(KeyboardInterrupt):
        list(b.map(print, [(4,)]))
    assert len(b._ray.cancelled) == 1  # the one left running, cancelled before the next map began
