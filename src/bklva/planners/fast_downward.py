"""Fast Downward behind a small interface: a classical task in, a status and a plan out.

The planner comes from the ``up-fast-downward`` wheel, which ships the compiled
search binary and the ``fast-downward.py`` driver; the driver runs with the
current interpreter. Each call gets its own temporary directory (the driver
writes ``output.sas`` and plan files into its working directory), a wall-clock
limit that kills the whole process group, and a memory limit.
"""

from __future__ import annotations

import enum
import importlib.util
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from bklva.compile.classical import ClassicalTask
from bklva.errors import PlannerError
from bklva.pddl.writer import write_pddl
from bklva.planners.sas import write_sas


class PlanStatus(enum.Enum):
    PLAN_FOUND = "plan found"
    UNSOLVABLE = "unsolvable"
    INCOMPLETE = "no plan found (search incomplete)"
    TIMEOUT = "timeout"
    OUT_OF_MEMORY = "out of memory"
    ERROR = "error"


# The driver's exit codes (driver/returncodes.py of Fast Downward).
_EXIT_STATUS = {
    0: PlanStatus.PLAN_FOUND, 1: PlanStatus.PLAN_FOUND, 2: PlanStatus.PLAN_FOUND, 3: PlanStatus.PLAN_FOUND,
    10: PlanStatus.UNSOLVABLE, 11: PlanStatus.UNSOLVABLE, 12: PlanStatus.INCOMPLETE, 13: PlanStatus.UNSOLVABLE,
    20: PlanStatus.OUT_OF_MEMORY, 21: PlanStatus.TIMEOUT, 22: PlanStatus.OUT_OF_MEMORY, 23: PlanStatus.TIMEOUT,
    24: PlanStatus.TIMEOUT,
}


@dataclass(frozen=True)
class PlanResult:
    status: PlanStatus
    plan: tuple[str, ...] | None
    cost: int | None
    seconds: float
    exit_code: int | None
    output: str = field(repr=False, default="")

    @property
    def solved(self) -> bool:
        return self.status is PlanStatus.PLAN_FOUND


@dataclass(frozen=True)
class FastDownwardConfig:
    """How to call Fast Downward.

    ``alias`` is a driver alias (``lama-first``, ``seq-opt-lmcut``, ...); ``search``, when
    given, is an explicit search string used instead. ``via`` picks the input: ``"sas"``
    writes the SAS+ task and runs the search component alone; ``"pddl"`` writes PDDL and runs
    the full driver (translator and search). Both must give the same answers.
    """

    alias: str | None = "lama-first"
    search: str | None = None
    time_limit: float = 60.0
    memory_limit_mb: int = 4096
    via: str = "sas"


def driver_path() -> Path:
    """The ``fast-downward.py`` driver inside the installed ``up-fast-downward`` wheel."""
    spec = importlib.util.find_spec("up_fast_downward")
    if spec is None or not spec.submodule_search_locations:
        raise PlannerError("Fast Downward is not installed: pip install 'up-fast-downward>=1.0,<2'")
    path = Path(list(spec.submodule_search_locations)[0]) / "downward" / "fast-downward.py"
    if not path.exists():
        raise PlannerError(f"the up-fast-downward wheel has no driver at {path}")
    return path


class FastDownward:
    """The classical planner; ``plan(task)`` never raises for planner outcomes, only returns them."""

    def __init__(self, config: FastDownwardConfig | None = None):
        self.config = config or FastDownwardConfig()
        if self.config.via not in ("sas", "pddl"):
            raise PlannerError(f"unknown planner input {self.config.via!r}: expected 'sas' or 'pddl'")
        if not self.config.alias and not self.config.search:
            raise PlannerError("give Fast Downward an alias or a search string")
        self.driver = driver_path()

    def plan(self, task: ClassicalTask) -> PlanResult:
        goal = dict()
        for f, v in task.goal:
            if goal.setdefault(f, v) != v:
                return PlanResult(PlanStatus.UNSOLVABLE, None, None, 0.0, None, "goal requires a fluent both true and false")
        start = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="bklva-fd-") as tmp:
            tmpdir = Path(tmp)
            if self.config.via == "sas":
                (tmpdir / "task.sas").write_text(write_sas(task))
                inputs = ["task.sas"]
            else:
                dom, prob = write_pddl(task)
                (tmpdir / "domain.pddl").write_text(dom)
                (tmpdir / "problem.pddl").write_text(prob)
                inputs = ["domain.pddl", "problem.pddl"]
            cmd = [sys.executable, str(self.driver), "--plan-file", "plan",
                   "--overall-memory-limit", f"{self.config.memory_limit_mb}M"]
            if self.config.search:
                cmd += inputs + ["--search", self.config.search]
            else:
                cmd += ["--alias", self.config.alias] + inputs
            try:
                proc = subprocess.Popen(
                    cmd, cwd=tmpdir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                    start_new_session=True,
                )
            except OSError as exc:
                raise PlannerError(f"cannot start Fast Downward: {exc}") from None
            try:
                out, _ = proc.communicate(timeout=self.config.time_limit)
            except subprocess.TimeoutExpired:
                _kill_group(proc)
                out, _ = proc.communicate()
                return PlanResult(PlanStatus.TIMEOUT, None, None, time.perf_counter() - start, None, out or "")
            seconds = time.perf_counter() - start
            code = proc.returncode
            status = _EXIT_STATUS.get(code, PlanStatus.ERROR)
            if status is not PlanStatus.PLAN_FOUND:
                return PlanResult(status, None, None, seconds, code, out)
            plan, cost = _read_plan(tmpdir)
            if plan is None:
                return PlanResult(PlanStatus.ERROR, None, None, seconds, code, out + "\n[bklva] exit 0 but no plan file")
            return PlanResult(status, plan, cost, seconds, code, out)


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _read_plan(tmpdir: Path) -> tuple[tuple[str, ...] | None, int | None]:
    """Read the last plan the driver wrote (``plan`` or, for anytime aliases, ``plan.N``)."""
    files = [p for p in tmpdir.iterdir() if p.name == "plan" or p.name.startswith("plan.")]
    if not files:
        return None, None

    def order(p: Path) -> int:
        suffix = p.name.partition(".")[2]
        return int(suffix) if suffix.isdigit() else 0

    text = max(files, key=order).read_text()
    steps = []
    cost = None
    for line in text.splitlines():
        line = line.strip()
        if line.startswith(";"):
            if "cost =" in line:
                try:
                    cost = int(line.split("cost =")[1].split()[0])
                except (IndexError, ValueError):
                    cost = None
            continue
        if line.startswith("(") and line.endswith(")"):
            steps.append(line[1:-1].strip().split()[0])
    return tuple(steps), cost
