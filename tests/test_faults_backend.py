"""`bklva eval --backend ...` bad input: one clear line, exit 2, nothing written, no Ray left running."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from fault_harness import Sandbox

HANG = 300.0  # only a hang waits this long: every wait below ends on an event
BASE = ("eval", "--tasks", "cup-pick-place", "--methods", "bklva", "--seeds", "1", "--no-progress", "--no-render",
        "--out", "ev")

CASES = [
    ("address-without-ray", ("--ray-address", "127.0.0.1:6379"), "--ray-address needs --backend ray"),
    ("shared-out-without-ray", ("--ray-shared-out",), "--ray-shared-out needs --backend ray"),
    ("unknown-backend", ("--backend", "dask"), "invalid choice: 'dask'"),
    ("rate-zero", ("--model-rate", "0"), "--model-rate must be a finite number of requests per minute above 0"),
    ("rate-nan", ("--model-rate", "nan"), "--model-rate must be"),
    ("attempts-zero", ("--backend", "ray", "--attempts", "0"), "--attempts must be at least 1"),
    ("timeout-inf", ("--backend", "ray", "--episode-timeout", "inf"), "--episode-timeout must be a finite number"),
    ("workers-zero", ("--backend", "ray", "--workers", "0"), "--workers must be at least 1"),
]


@pytest.fixture
def box(tmp_path, capsys, monkeypatch):
    return Sandbox(tmp_path, capsys, monkeypatch)


@pytest.mark.parametrize("case, extra, match", CASES, ids=[c[0] for c in CASES])
def test_bad_backend_options(box, case, extra, match):
    box.expect_error(*BASE, *extra, match=match)


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed: pip install 'bklva[ray]'")
def test_an_address_where_no_ray_listens_fails_in_seconds(box):
    with socket.socket() as s:  # a port nothing listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        box.expect_error(*BASE, "--backend", "ray", "--ray-address", f"127.0.0.1:{port}",
                         match=f"cannot reach the Ray cluster at 127.0.0.1:{port}", allowed=("ev",))


def _sweep(out):
    from bklva.app.runner import EvalConfig

    return EvalConfig(tasks=("cup-pick-place", "drawer-cleaning"), methods=("bklva",), seeds=2, render=False, out=str(out))


@pytest.mark.parametrize("fault", ["exit", "hang"])
def test_the_local_pool_runs_a_lost_or_hung_episode_again(tmp_path, monkeypatch, capsys, fault):
    from bklva.app.backends import LocalBackend
    from bklva.app.runner import FAULT_EXIT_ENV, run_eval

    key = "drawer-cleaning__bklva__s0__n0"
    monkeypatch.setenv(FAULT_EXIT_ENV, str(tmp_path))
    (tmp_path / f"{key}.{fault}").touch()  # its first run exits at once, or sleeps for an hour
    # The limit only has to catch the hang (an hour), not a normal episode on a loaded machine.
    rows = run_eval(_sweep(tmp_path / "ev"), progress=False, backend=LocalBackend(2, attempts=2, timeout=90))
    assert not (tmp_path / f"{key}.{fault}").exists()
    assert [r["success"] for r in rows] == [True] * 4, [r["reason"] for r in rows]
    why = "a worker process was lost" if fault == "exit" else "timed out after 90 s"
    assert f"episode {key}: run 1 failed ({why}" in capsys.readouterr().err
    lines = (tmp_path / "ev" / "results.jsonl").read_text().splitlines()
    assert sorted(json.loads(x)["key"] for x in lines) == sorted(r["key"] for r in rows)  # each once


def test_an_episode_past_its_time_on_every_run_is_an_error_row_and_the_others_finish(tmp_path, monkeypatch):
    from bklva.app.backends import LocalBackend
    from bklva.app.runner import FAULT_EXIT_ENV, run_eval

    key = "cup-pick-place__bklva__s1__n0"
    monkeypatch.setenv(FAULT_EXIT_ENV, str(tmp_path))
    (tmp_path / f"{key}.hang").touch()
    rows = {r["key"]: r for r in run_eval(_sweep(tmp_path / "ev"), progress=False,
                                          backend=LocalBackend(2, attempts=1, timeout=90))}
    assert rows.pop(key)["reason"] == "error: timed out after 90 s (attempt 1 of 1)"
    assert all(r["success"] for r in rows.values()) and len(rows) == 3  # stopped beside it: run again, uncharged


def _listener(answer: bytes | None):
    """A TCP listener on 127.0.0.1 that accepts, then sends ``answer`` (None: nothing, ever)."""
    import threading

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    held = []

    def serve():
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            held.append(conn)
            if answer is not None:
                try:
                    conn.sendall(answer)
                except OSError:
                    pass

    threading.Thread(target=serve, daemon=True).start()
    return srv, held


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed: pip install 'bklva[ray]'")
@pytest.mark.parametrize("answer, match", [(None, "accepted a connection but did not answer within"),
                                           (b"HTTP/1.1 400 Bad Request\r\n\r\n", "is not a Ray cluster"),
                                           (b"\x00" * 3, "is not a Ray cluster")],
                         ids=["silent", "http", "junk"])
def test_an_address_where_something_else_listens_ends_with_one_line(box, answer, match):
    srv, held = _listener(answer)
    try:
        port = srv.getsockname()[1]
        box.expect_error(*BASE, "--backend", "ray", "--ray-address", f"127.0.0.1:{port}", match=match, allowed=("ev",))
    finally:
        srv.close()
        for c in held:
            c.close()


def _tree(root: int) -> dict[int, str]:
    from bklva.app.backends import _descendants

    return _descendants(root)


def _running(procs: dict[int, str]) -> list[int]:
    out = []
    for pid, start in procs.items():
        try:
            fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[19] == start and fields[0] != "Z":
            out.append(pid)
    return out


@pytest.mark.skipif(importlib.util.find_spec("ray") is None or not sys.platform.startswith("linux"),
                    reason="needs ray and Linux's /proc")
def test_a_sigkilled_ray_eval_leaves_no_ray_process(tmp_path):
    """The local Ray that `eval --backend ray` starts ends with it, even when it is SIGKILLed mid-episode."""
    from bklva.app.runner import FAULT_EXIT_ENV

    faults = tmp_path / "faults"  # this test's own fault markers
    faults.mkdir()
    (faults / "cup-pick-place__bklva__s0__n0.hang").touch()  # the episode sleeps for an hour
    env = {**os.environ, FAULT_EXIT_ENV: str(faults)}
    proc = subprocess.Popen([sys.executable, "-m", "bklva.cli", *BASE[:-1], str(tmp_path / "ev"), "--backend", "ray",
                             "--workers", "1"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        end = time.monotonic() + HANG
        while (faults / "cup-pick-place__bklva__s0__n0.hang").exists():  # the episode has started
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            assert time.monotonic() < end, "the episode never started"
            time.sleep(0.1)
        procs = _tree(proc.pid)
        assert len(procs) >= 3, procs  # Ray's own processes, the worker, the reaper
        proc.kill()
        proc.wait()
        end = time.monotonic() + HANG
        while _running(procs):
            assert time.monotonic() < end, f"still running after {HANG:g} s: {_running(procs)}"
            time.sleep(0.2)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in _running(procs if "procs" in locals() else {}):
            os.kill(pid, signal.SIGKILL)
