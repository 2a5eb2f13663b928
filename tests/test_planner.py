"""The Fast Downward wrapper, with the real planner from the up-fast-downward wheel."""

from __future__ import annotations

import pytest

from bklva.belief.state import Belief
from bklva.compile.classical import CAction, CEffect, ClassicalTask, Origin
from bklva.compile.ktranslate import k_translate
from bklva.compile.tagged import tagged_translate
from bklva.pddl.ground import ground
from bklva.pddl.reader import load_task
from bklva.errors import PlannerError
from bklva.planners.fast_downward import (
    VIAS,
    FastDownward,
    FastDownwardConfig,
    PlanStatus,
    driver_path,
    search_binary,
    search_options,
)


def _chain(n: int, reachable: bool = True) -> ClassicalTask:
    """Fluents f0..fn; action i moves f_i to f_{i+1}; the goal is f_n (unreachable if the last step is missing)."""
    acts = [CAction(f"step{i}", ((i, True),), (CEffect((), i + 1, True), CEffect((), i, False)), 1, Origin("infer"))
            for i in range(n if reachable else n - 1)]
    return ClassicalTask("chain", tuple(f"f{i}" for i in range(n + 1)), frozenset(), frozenset({0}),
                         ((n, True),), tuple(acts), ())


@pytest.mark.parametrize("via", VIAS)
def test_plan_found(via):
    r = FastDownward(FastDownwardConfig(via=via)).plan(_chain(4))
    assert r.status is PlanStatus.PLAN_FOUND
    assert r.plan == ("step0", "step1", "step2", "step3") and r.cost == 4


@pytest.mark.parametrize("via", VIAS)
def test_unsolvable(via):
    r = FastDownward(FastDownwardConfig(via=via)).plan(_chain(4, reachable=False))
    assert r.status in (PlanStatus.UNSOLVABLE, PlanStatus.INCOMPLETE) and r.plan is None
    assert r.output  # the planner's own words are kept


def _toggles(n: int) -> ClassicalTask:
    """n independent switches and an unreachable goal: blind search must visit all 2**n states.

    The goal needs every switch on and a fluent nothing sets, so every switch is relevant to it.
    """
    acts = [CAction(f"on{i}", (), (CEffect((), i, True),), 1, Origin("infer")) for i in range(n)]
    acts += [CAction(f"off{i}", (), (CEffect((), i, False),), 1, Origin("infer")) for i in range(n)]
    acts.append(CAction("finish", tuple((i, True) for i in range(n)) + ((n + 1, True),),
                        (CEffect((), n, True),), 1, Origin("infer")))
    return ClassicalTask("toggles", tuple(f"s{i}" for i in range(n + 2)), frozenset(), frozenset(),
                         ((n, True),), tuple(acts), ())


def _downward_processes() -> set[int]:
    import os

    pids = set()
    for pid in os.listdir("/proc"):
        if pid.isdigit():
            try:
                with open(f"/proc/{pid}/cmdline", "rb") as fh:
                    if b"bklva-timeout-probe" in fh.read():
                        pids.add(int(pid))
            except OSError:
                pass
    return pids


@pytest.mark.parametrize("via", ["sas", "sas-driver"])
def test_timeout_kills_the_whole_process_group(via):
    # The search string carries a marker so the test can look for survivors afterwards.
    cfg = FastDownwardConfig(alias=None, search="astar(blind(description=\"bklva-timeout-probe\"))", time_limit=1.0,
                             via=via)
    r = FastDownward(cfg).plan(_toggles(26))
    assert r.status is PlanStatus.TIMEOUT, r.output[-1500:]
    assert r.seconds < 120  # the 1 s limit held: only a planner left running reaches this, however slow the machine
    assert not _downward_processes()


def test_bad_search_is_an_error_with_output():
    r = FastDownward(FastDownwardConfig(alias=None, search="no_such_search()")).plan(_chain(2))
    assert r.status is PlanStatus.ERROR and r.exit_code not in (0, None)
    assert "no_such_search" in r.output


@pytest.mark.parametrize("via", VIAS)
def test_memory_limit_is_passed(via):
    # The task the planner solves within 64 MB cannot even start within 1 MB: the limit
    # reaches the planner's processes on every path (running out during the search has
    # its own status: see the next test).
    assert FastDownward(FastDownwardConfig(memory_limit_mb=64, via=via)).plan(_chain(2)).status is PlanStatus.PLAN_FOUND
    r = FastDownward(FastDownwardConfig(memory_limit_mb=1, via=via)).plan(_chain(2))
    assert r.status is PlanStatus.ERROR and r.plan is None


def test_search_runs_out_of_memory_with_its_own_exit_code():
    # Blind search over 2**26 states needs far more than 30 MB; the binary starts within it.
    cfg = FastDownwardConfig(alias=None, search="astar(blind())", memory_limit_mb=30, time_limit=600)
    r = FastDownward(cfg).plan(_toggles(26))
    assert r.status is PlanStatus.OUT_OF_MEMORY and r.exit_code == 22, r.output[-1500:]


def test_direct_search_runs_the_binary_not_the_driver():
    fd = FastDownward()
    assert fd.direct and search_binary().name == "downward"
    r = fd.plan(_chain(3))
    assert r.solved
    assert "Running search" not in r.output  # the driver's log line
    assert "Search time" in r.output  # the search binary's own report


def test_aliases_come_from_the_drivers_table():
    opts = search_options(FastDownwardConfig(alias="lama-first"))
    assert opts[0] == "--search" and opts[1].startswith("let(hlm") and "lazy_greedy" in opts[1]
    assert search_options(FastDownwardConfig(alias=None, search="astar(blind())")) == ["--search", "astar(blind())"]
    assert search_options(FastDownwardConfig(alias="seq-opt-fdss-1")) is None  # a portfolio: the driver runs it
    with pytest.raises(PlannerError, match="unknown Fast Downward alias"):
        FastDownward(FastDownwardConfig(alias="no-such-alias"))


def test_anytime_alias_and_portfolio_give_plans():
    for alias in ("lama", "seq-opt-fdss-1"):
        r = FastDownward(FastDownwardConfig(alias=alias, time_limit=300)).plan(_chain(3))
        assert r.status is PlanStatus.PLAN_FOUND and r.plan == ("step0", "step1", "step2"), (alias, r.output[-1500:])


def test_driver_is_the_wheels():
    assert driver_path().name == "fast-downward.py"


@pytest.mark.parametrize("kind", ["k", "tagged"])
def test_sas_and_pddl_paths_agree_on_optimal_cost(fetch_paths, kind):
    task, _ = load_task(*fetch_paths)
    g = ground(task)
    b = Belief.initial(g)
    ct = k_translate(g, b.known_true, b.known_false) if kind == "k" else tagged_translate(g, b.worlds)
    costs = set()
    for via in VIAS:
        r = FastDownward(FastDownwardConfig(alias=None, search="astar(blind())", via=via)).plan(ct)
        assert r.status is PlanStatus.PLAN_FOUND, r.output[-2000:]
        costs.add(r.cost)
    assert len(costs) == 1


def test_process_seconds_is_part_of_the_call():
    r = FastDownward().plan(_chain(3))
    assert r.solved and r.process_seconds is not None and 0 < r.process_seconds <= r.seconds


def test_symk_finds_the_same_optimum_as_astar(fetch_paths):
    task, _ = load_task(*fetch_paths)
    g = ground(task)
    b = Belief.initial(g)
    ct = k_translate(g, b.known_true, b.known_false)
    astar = FastDownward(FastDownwardConfig(alias=None, search="astar(blind())")).plan(ct)
    for via in ("sas", "pddl"):
        symk = FastDownward(FastDownwardConfig(planner="symk", alias=None, search="sym_bd()", via=via)).plan(ct)
        assert symk.status is PlanStatus.PLAN_FOUND, symk.output[-1500:]
        assert symk.cost == astar.cost


def test_unknown_planner_is_refused():
    with pytest.raises(PlannerError, match="unknown planner"):
        FastDownward(FastDownwardConfig(planner="no-such-planner"))
