"""Fast Downward behind a small interface: a classical task in, a status and a plan out.

The planner comes from the ``up-fast-downward`` wheel, which ships the compiled
search binary and the ``fast-downward.py`` driver. Both translations are already
ground, so by default (``via="sas"``) bklva writes the SAS+ task itself and runs
the search binary directly on it: the driver is a Python program whose start-up
(an interpreter, its imports, a second process for the search) cost about 50 ms
per call, ten times what the search binary needs to start. The driver stays
available: ``via="pddl"`` writes PDDL and runs translator and search through it,
``via="sas-driver"`` hands the driver the SAS+ file (the path before the direct
one, kept so that the two can be compared). Portfolio aliases (``seq-opt-fdss-1``
...) need the driver, which runs them.

Every path gets its own temporary directory per call (the planner writes its
plan files into its working directory), a wall-clock limit that kills the whole
process group, and a memory limit (``RLIMIT_AS`` on the search process, as the
driver sets it). The direct path reads the same exit codes the driver passes on.
"""

from __future__ import annotations

import enum
import importlib
import importlib.util
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from bklva.compile.classical import ClassicalTask
from bklva.compile.writer import write_pddl
from bklva.errors import PlannerError
from bklva.limits import check_fields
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
    # of ``seconds``: from starting the planner process to its end (the rest is bklva's own work:
    # writing the task, the temporary directory, reading the plan)
    process_seconds: float | None = None

    @property
    def solved(self) -> bool:
        return self.status is PlanStatus.PLAN_FOUND


@dataclass(frozen=True)
class FastDownwardConfig:
    """How to call Fast Downward.

    ``alias`` is a driver alias (``lama-first``, ``seq-opt-lmcut``, ...); ``search``, when
    given, is an explicit search string used instead. ``via`` picks the input: ``"sas"``
    writes the SAS+ task and runs the search binary on it directly; ``"sas-driver"`` hands
    the same SAS+ file to the driver; ``"pddl"`` writes PDDL and runs the full driver
    (translator and search). All must give the same answers. ``relevant_only`` writes only
    the part of the SAS+ task the goal depends on (``bklva.planners.sas``); ``False`` writes
    all of it, as before that analysis existed (for comparisons). ``planner`` picks the
    wheel: ``fast-downward`` or ``symk`` (SymK, Fast Downward's code base with symbolic
    search: ``search="sym_bd()"`` is optimal and supports conditional effects and axioms).
    """

    alias: str | None = "lama-first"
    search: str | None = None
    time_limit: float = 60.0
    memory_limit_mb: int = 4096
    via: str = "sas"
    relevant_only: bool = True
    planner: str = "fast-downward"

    def __post_init__(self) -> None:
        check_fields(self, {"time_limit": "planner_timeout", "memory_limit_mb": "planner_memory"})


VIAS = ("sas", "sas-driver", "pddl")


# Planners built on Fast Downward's code base, each from its own wheel: (module, folder, pip name).
PLANNERS = {
    "fast-downward": ("up_fast_downward", "downward", "up-fast-downward>=1.0,<2"),
    "symk": ("up_symk", "symk", "up-symk>=1.3"),  # SymK: symbolic (BDD) search, optimal with conditional effects
}


def _downward_dir(planner: str = "fast-downward") -> Path:
    if planner not in PLANNERS:
        raise PlannerError(f"unknown planner {planner!r}: expected one of {', '.join(PLANNERS)}")
    module, folder, pip_name = PLANNERS[planner]
    spec = importlib.util.find_spec(module)
    if spec is None or not spec.submodule_search_locations:
        raise PlannerError(f"{planner} is not installed: pip install '{pip_name}'")
    return Path(list(spec.submodule_search_locations)[0]) / folder


def driver_path(planner: str = "fast-downward") -> Path:
    """The ``fast-downward.py`` driver inside the planner's installed wheel."""
    path = _downward_dir(planner) / "fast-downward.py"
    if not path.exists():
        raise PlannerError(f"the {planner} wheel has no driver at {path}")
    return path


def search_binary(planner: str = "fast-downward") -> Path:
    """The compiled search component (``builds/release/bin/downward``) inside the planner's wheel."""
    path = _downward_dir(planner) / "builds" / "release" / "bin" / "downward"
    if not path.exists():
        raise PlannerError(f"the {planner} wheel has no search binary at {path}")
    return path


@lru_cache(maxsize=None)
def _driver_aliases(planner: str = "fast-downward") -> tuple[dict[str, list[str]], frozenset[str]]:
    """The driver's own alias table (``driver/aliases.py`` of the wheel) and its portfolio names.

    Read from the driver, not copied, so an alias means exactly what it means to the driver.
    The driver package is loaded under a private name: its own name, ``driver``, is too
    generic to put on ``sys.path``.
    """
    pkg_dir = _downward_dir(planner) / "driver"
    name = "_bklva_driver_" + planner.replace("-", "_")
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, pkg_dir / "__init__.py",
                                                      submodule_search_locations=[str(pkg_dir)])
        if spec is None or spec.loader is None:
            raise PlannerError(f"cannot read the {planner} driver at {pkg_dir}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    aliases = importlib.import_module(f"{name}.aliases")
    return dict(aliases.ALIASES), frozenset(aliases.PORTFOLIOS)


def search_options(config: FastDownwardConfig) -> list[str] | None:
    """The search binary's command-line options for ``config``; None for a portfolio (driver only)."""
    if config.search:
        return ["--search", config.search]
    table, portfolios = _driver_aliases(config.planner)
    if config.alias in table:
        # as the driver's set_options_for_alias does
        return [x.replace(" ", "").replace("\n", "") for x in table[config.alias]]
    if config.alias in portfolios:
        return None
    raise PlannerError(f"unknown Fast Downward alias {config.alias!r}; known: {', '.join(sorted(table))}, "
                       f"and the portfolios {', '.join(sorted(portfolios))}")


class FastDownward:
    """The classical planner; ``plan(task)`` never raises for planner outcomes, only returns them."""

    def __init__(self, config: FastDownwardConfig | None = None):
        self.config = config or FastDownwardConfig()
        if self.config.via not in VIAS:
            raise PlannerError(f"unknown planner input {self.config.via!r}: expected one of {', '.join(VIAS)}")
        if not self.config.alias and not self.config.search:
            raise PlannerError("give Fast Downward an alias or a search string")
        self.driver = driver_path(self.config.planner)
        self._options: list[str] | None = None
        if self.config.via == "sas":
            self._options = search_options(self.config)  # None: a portfolio, which the driver runs
            self.binary = search_binary(self.config.planner)

    @property
    def direct(self) -> bool:
        """Whether calls run the search binary directly (SAS+ input, no driver)."""
        return self._options is not None

    def plan(self, task: ClassicalTask) -> PlanResult:
        goal = dict()
        for f, v in task.goal:
            if goal.setdefault(f, v) != v:
                return PlanResult(PlanStatus.UNSOLVABLE, None, None, 0.0, None, "goal requires a fluent both true and false")
        start = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="bklva-fd-") as tmp:
            tmpdir = Path(tmp)
            stdin_text = None
            if self.direct:
                stdin_text = write_sas(task, relevant=self.config.relevant_only)
                cmd = [*_limited(self.config.memory_limit_mb, self.config.time_limit),
                       str(self.binary), *self._options, "--internal-plan-file", "plan"]
            else:
                if self.config.via in ("sas", "sas-driver"):
                    (tmpdir / "task.sas").write_text(write_sas(task, relevant=self.config.relevant_only))
                    inputs = ["task.sas"]
                else:
                    dom, prob = write_pddl(task)
                    (tmpdir / "domain.pddl").write_text(dom)
                    (tmpdir / "problem.pddl").write_text(prob)
                    inputs = ["domain.pddl", "problem.pddl"]
                # The overall time limit (CPU time, a few seconds past the wall-clock one that bklva
                # enforces) is a backstop that ends an orphaned driver's search.
                cmd = [sys.executable, str(self.driver), "--plan-file", "plan",
                       "--overall-memory-limit", f"{self.config.memory_limit_mb}M",
                       "--overall-time-limit", f"{math.ceil(self.config.time_limit) + 5}s"]
                if self.config.search:
                    cmd += inputs + ["--search", self.config.search]
                else:
                    cmd += ["--alias", self.config.alias] + inputs
                    if self.config.alias in _driver_aliases(self.config.planner)[1]:
                        # portfolios divide a time budget among their searches; the driver needs it
                        cmd[2:2] = ["--search-time-limit", f"{max(1, math.floor(self.config.time_limit))}s"]
            cmd = [*_dies_with_us(direct=self.direct), *cmd]
            spawned = time.perf_counter()
            try:
                proc = subprocess.Popen(
                    cmd, cwd=tmpdir, stdin=subprocess.PIPE if stdin_text is not None else subprocess.DEVNULL,
                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                    start_new_session=True,
                )
            except OSError as exc:
                raise PlannerError(f"cannot start Fast Downward: {exc}") from None
            try:
                out, _ = proc.communicate(stdin_text, timeout=self.config.time_limit)
            except subprocess.TimeoutExpired:
                _kill_group(proc)
                out, _ = proc.communicate()
                return PlanResult(PlanStatus.TIMEOUT, None, None, time.perf_counter() - start, None, out or "")
            finally:
                if proc.poll() is None:  # an exception other than the timeout (KeyboardInterrupt)
                    _kill_group(proc)
            ended = time.perf_counter()
            seconds = ended - start
            code = proc.returncode
            status = _EXIT_STATUS.get(code, PlanStatus.ERROR)
            if code is not None and code < 0:
                out += f"\n[bklva] the planner was killed by signal {-code}"
            if status is not PlanStatus.PLAN_FOUND:
                return PlanResult(status, None, None, seconds, code, out, ended - spawned)
            plan, cost = _read_plan(tmpdir)
            seconds = time.perf_counter() - start
            if plan is None:
                return PlanResult(PlanStatus.ERROR, None, None, seconds, code,
                                  out + "\n[bklva] exit 0 but no plan file", ended - spawned)
            return PlanResult(status, plan, cost, seconds, code, out, ended - spawned)


def _limited(memory_limit_mb: int, time_limit: float) -> list[str]:
    """A command prefix that starts the search with its address-space and CPU-time limits.

    Memory is limited as the driver limits it (``RLIMIT_AS``, from the start of the process);
    the search reports running out as exit code 22. The limits are set by a POSIX shell that
    then ``exec``s the search in its place (same process, same group), not by a pre-exec
    function, which is unsafe in a program with threads. The wall-clock limit is enforced by
    the caller; the CPU-time limit (soft, a few seconds beyond it) is a backstop so that a
    search whose caller died still ends.
    """
    kb = memory_limit_mb * 1024
    cpu = math.ceil(time_limit) + 5
    return ["/bin/sh", "-c", f'ulimit -v {kb} && ulimit -S -t {cpu} && exec "$0" "$@"']


@lru_cache(maxsize=1)
def _setpriv() -> str | None:
    """util-linux's ``setpriv`` where it can set a parent-death signal (Linux), else None."""
    if not sys.platform.startswith("linux"):
        return None
    path = shutil.which("setpriv")
    if path is None:
        return None
    try:
        ok = subprocess.run([path, "--pdeathsig", "KILL", "true"], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=30).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return None
    return path if ok else None


# The driver runs the translator and the search as its own children: a shell that stays their
# parent kills the whole process group (``kill 0``) when it gets SIGTERM, which the kernel sends it
# the moment bklva dies. stdin is handed on explicitly (an ``&`` job's stdin is /dev/null).
_REAPER = 'trap "kill -KILL 0" TERM; exec 3<&0; "$0" "$@" <&3 3<&- & wait $!'


def _dies_with_us(*, direct: bool) -> list[str]:
    """A command prefix that makes the planner's processes die with bklva, however bklva ends.

    Each planner call runs in its own session (process group), which ``plan`` kills on a timeout
    or an exception; a SIGTERM or SIGKILL of bklva runs no code of bklva's, so the kernel must do
    it: Linux's parent-death signal (``PR_SET_PDEATHSIG``, set by ``setpriv``, kept across
    ``exec``). The direct search is bklva's own child and gets SIGKILL; the driver's children
    are reached through the reaper shell above. Where ``setpriv`` is missing (not Linux), the CPU
    time limits (``_limited``, the driver's ``--overall-time-limit``) still end an orphaned search.
    A pre-exec function would do the same without ``setpriv``, but is unsafe in a threaded program.
    """
    path = _setpriv()
    if path is None:
        return []
    if direct:
        return [path, "--pdeathsig", "KILL"]
    return [path, "--pdeathsig", "TERM", "/bin/sh", "-c", _REAPER]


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
