"""A `bklva contingent` that is stopped by SIGTERM or SIGKILL leaves no planner process running.

The planner is replaced by stand-ins that record their process ids and then wait for ever: the
search binary itself (the direct SAS+ path) and a driver that starts a child of its own, as Fast
Downward's driver starts the translator and the search (``--planner-input pddl``). Every wait is
on an event (a file appearing, a process ending), bounded only by a limit that catches a hang.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from bklva.models import server

FETCH = Path(__file__).resolve().parents[1] / "src" / "bklva" / "data" / "problems" / "fetch"
HANG = 120.0  # only a hang waits this long

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="checks Linux's process table")

# Runs `bklva contingent` with the planner's search binary and driver replaced by stand-ins.
DRIVER = textwrap.dedent("""
    import os, sys
    from pathlib import Path
    from bklva.planners import fast_downward as fd
    pids = Path(os.environ["PIDS"])
    fd.search_binary = lambda planner="fast-downward": Path(os.environ["FAKE_SEARCH"])
    fd.driver_path = lambda planner="fast-downward": Path(os.environ["FAKE_DRIVER"])
    from bklva.cli import main
    sys.exit(main(sys.argv[1:]))
""")
# The search: record its pid, then wait far longer than any test.
SEARCH = '#!/bin/sh\necho $$ > "$PIDS/search-$$"\nexec sleep 100000\n'
# The driver (run by Python): start the search as its own child, as Fast Downward's driver does.
FAKE_DRIVER = textwrap.dedent("""
    import os, subprocess, sys
    open(os.path.join(os.environ["PIDS"], f"driver-{os.getpid()}"), "w").close()
    subprocess.call([os.environ["FAKE_SEARCH"]])
""")


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"  # a zombie has ended; its parent has not reaped it yet


def _wait_for(what, check, limit: float = HANG) -> None:
    end = time.monotonic() + limit
    while not check():
        assert time.monotonic() < end, f"waited {limit:g} s for {what}"
        time.sleep(0.05)


@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL"])
@pytest.mark.parametrize("planner_input", ["sas", "pddl"])
def test_a_stopped_contingent_leaves_no_planner_running(tmp_path, how, planner_input):
    pids = tmp_path / "pids"
    pids.mkdir()
    (tmp_path / "driver.py").write_text(DRIVER)
    search = tmp_path / "search"
    search.write_text(SEARCH)
    search.chmod(0o755)
    (tmp_path / "fake-driver.py").write_text(FAKE_DRIVER)
    tmp = tmp_path / "tmp"  # the planner's temporary folders go here, to be checked afterwards
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp), "PIDS": str(pids), "FAKE_SEARCH": str(search), "FAKE_DRIVER": str(tmp_path / "fake-driver.py"),
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1] / "src"),
                                         os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, str(tmp_path / "driver.py"), "contingent", str(FETCH / "domain.pddl"),
                             str(FETCH / "problem.pddl"), "--planner-input", planner_input, "--planner-timeout", "1000"],
                            env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _wait_for("the planner to start", lambda: any(p.name.startswith("search-") for p in pids.iterdir())
                  or proc.poll() is not None)
        assert proc.poll() is None, proc.stderr.read().decode()
        started = [int(p.name.partition("-")[2]) for p in pids.iterdir()]
        assert all(_alive(p) for p in started)
        proc.send_signal(getattr(signal, how))
        proc.wait(timeout=HANG)
        _wait_for(f"the planner's processes {started} to end", lambda: not any(_alive(p) for p in started))
        if how == "SIGTERM":  # a SIGTERM runs bklva's clean-up: exit 143, no temporary folder left behind
            assert proc.returncode == 143, proc.stderr.read().decode()
            assert not [p.name for p in tmp.iterdir() if p.name.startswith("bklva-fd-")]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for p in pids.iterdir():  # whatever still runs after a failure: end it here
            pid = int(p.name.partition("-")[2])
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


# A parent that starts a LocalServer, records the server's pid, and waits for ever. With
# STAND_IN set, the server is Python's own http.server serving a folder that has /v1/models
# (LocalServer only needs that answer), so the test runs where llama.cpp is not installed.
SERVER_PARENT = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    from bklva.models import server

    class StandIn(server.LocalServer):
        def command(self):
            return [sys.executable, "-m", "http.server", "--bind", "127.0.0.1", "--directory",
                    os.environ["STAND_IN"], str(self.port)]

    s = (StandIn(model_path=sys.executable) if os.environ.get("STAND_IN") else server.LocalServer(startup_timeout=600))
    s.start()
    Path(os.environ["PIDS"], f"server-{s._proc.pid}").touch()
    while True:
        time.sleep(3600)
""")


@pytest.mark.parametrize("kind", ["stand-in", pytest.param("llama.cpp", marks=pytest.mark.skipif(
    not server.available(), reason="llama.cpp's server or the SmolLM2 model is not installed"))])
def test_a_local_model_server_dies_with_its_sigkilled_parent(tmp_path, kind):
    pids = tmp_path / "pids"
    pids.mkdir()
    env = {**os.environ, "PIDS": str(pids),
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1] / "src"),
                                         os.environ.get("PYTHONPATH", "")])}
    if kind == "stand-in":
        (tmp_path / "site" / "v1").mkdir(parents=True)
        (tmp_path / "site" / "v1" / "models").write_text('{"object": "list", "data": []}')
        env["STAND_IN"] = str(tmp_path / "site")
    parent = subprocess.Popen([sys.executable, "-c", SERVER_PARENT], env=env, cwd=tmp_path,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    started: list[int] = []
    try:
        # A real model takes a while to load on a loaded machine: the limit only catches a hang.
        _wait_for("the server to answer", lambda: any(pids.iterdir()) or parent.poll() is not None, limit=600)
        assert parent.poll() is None, parent.stderr.read().decode()
        started = [int(p.name.partition("-")[2]) for p in pids.iterdir()]
        assert all(_alive(p) for p in started)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=HANG)
        _wait_for(f"the server {started} to end after its parent", lambda: not any(_alive(p) for p in started))
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        for pid in started:  # a server that outlived the test's limit: end it here
            if _alive(pid):
                os.killpg(pid, signal.SIGKILL)
