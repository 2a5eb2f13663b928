"""Success, optimal length and SPL for the robot tasks."""

from __future__ import annotations

import importlib.util
import re
import time
from dataclasses import dataclass, replace

from bklva.compile.ktranslate import k_translate
from bklva.errors import BklvaError
from bklva.evaluation.known_world import known_world_task, pattern_option, shorten_plan
from bklva.pddl.ground import ground
from bklva.pddl.model import ContingentTask, Problem
from bklva.planners.fast_downward import FastDownward, FastDownwardConfig, PlanStatus
from bklva.tasks import robot_domain
from bklva.tasks.world import World, sensed_atoms

OPTIMAL_SEARCH = "astar(hmax())"  # admissible and, unlike LM-cut, handles conditional effects

# Optimal planners. The K-translation of the known world has conditional effects and axioms,
# which only A* with h_max / blind search and SymK handle; the known-world task written without
# them (``bklva.evaluation.known_world``) admits LM-cut and pattern databases. Measured on the
# scaling tasks (benchmarks/scaling.py, docs/scaling.md): A* with LM-cut on the known-world task
# solves in well under a second what the K-translation's searches needed most of a minute for
# (4 drawers, 8 cups) and reaches 16 cups; SymK's bidirectional symbolic search (on the task as
# Fast Downward's translator writes it, with mutex groups) solves some sizes LM-cut does not
# (6 drawers). Neither proves an optimum at 8 drawers or 32 cups within minutes: the drawers
# (cups) are nearly independent sub-tasks, and A* expands the interleavings of those below the
# optimum. Most of those optima are proven instead by matching bounds ("known-bounds"): a plan
# found by a satisficing search (an upper bound) whose cost equals an admissible lower bound -
# the largest f-value A* reached, h(initial state) the first of them - is optimal. The lower
# bound is A* with the larger of LM-cut and canonical pattern databases over the task's nearly
# independent parts (``known_world.disjoint_patterns``), which see what LM-cut does not (a drawer
# opened must be closed again): with it A* finishes at 8 and 16 drawers in seconds.
# Measured on the known-world task of 8 drawers, seed 0 (optimum 48; Fast Downward's search binary,
# 30-40 s each): h of the initial state 40 with LM-cut and with additive Cartesian abstractions
# (cegar), 30 with iPDB, 32 with merge-and-shrink (bisimulation, 50k states), none within 40 s
# with canonical PDBs over all interesting pairs; partial-order reduction (atom-centric or
# simple stubborn sets) prunes nothing, since nearly every action reads the hand; none of these
# finishes. With the disjoint patterns A* finishes in 0.4 s.
# So the default, "auto", runs "known-bounds" on the known-world task for two thirds of the
# limit, then SymK on it for the rest (SymK's own lower bound is compared with the plan too);
# where the task cannot be written without conditional effects, A* with h_max on the
# K-translation for a few seconds, then SymK on it.
OPTIMAL_PLANNERS = {
    "symk": FastDownwardConfig(planner="symk", alias=None, search="sym_bd()", via="pddl"),
    "fd-hmax": FastDownwardConfig(alias=None, search=OPTIMAL_SEARCH, via="sas"),
    "fd-blind": FastDownwardConfig(alias=None, search="astar(blind())", via="sas"),
    "known-lmcut": FastDownwardConfig(alias=None, search="astar(lmcut())", via="sas"),
    # {patterns}: the task's disjoint patterns (known_world.pattern_option), filled in per task
    "known-pdb": FastDownwardConfig(alias=None, search="astar(max([lmcut(),cpdbs({patterns})]))", via="sas"),
    "known-bounds": FastDownwardConfig(alias=None, search="astar(max([lmcut(),cpdbs({patterns})]))", via="sas"),
    "known-symk": FastDownwardConfig(planner="symk", alias=None, search="sym_bd()", via="pddl"),
}
KNOWN_WORLD = ("known-lmcut", "known-pdb", "known-bounds", "known-symk")  # the planners that search the known-world task
# The upper bound of "known-bounds": a satisficing search on the known-world task (its plan's cost)
UPPER_BOUND_PLANNER = FastDownwardConfig(alias="lama-first", via="sas")
UPPER_BOUND_SHARE = 0.1  # of a "known-bounds" limit, at most UPPER_BOUND_SECONDS
UPPER_BOUND_SECONDS = 20.0
PROBE_SECONDS = 5.0  # "known-bounds": the first A* run (``_growing``), enough where h(initial state) meets the plan
DEFAULT_OPTIMAL_PLANNER = "auto"
AUTO_FIRST_SECONDS = 5.0  # "auto" on the K-translation: A* with h_max first (fast on small tasks), SymK with the rest
AUTO_LMCUT_SHARE = 2 / 3  # "auto" on the known-world task: the A* bounds' share of the limit, SymK the rest
OPTIMAL_TIME_LIMIT = 60.0


def _known_world(world: World):
    """The ground known-world task and its K-translation (sensed atoms unknown, observations truthful),
    and the same task without conditional effects (None where it cannot be written so)."""
    domain = robot_domain()
    problem = Problem(f"{world.task}-{world.seed}", domain.name, world.types, world.atoms, frozenset(), (), world.goal)
    task = ContingentTask(domain, problem, {**domain.constants, **world.types})
    sensed = frozenset() if world.fully_observable else sensed_atoms(world)
    g = ground(replace(task, problem=replace(problem, facts=world.atoms - sensed, unknown=sensed)))
    return g, sensed, known_world_task(g, world.atoms, sensed)


def _k_translated(g, world: World, sensed):
    known_true = frozenset(a for a in g.fluents if a in world.atoms and a not in sensed)
    known_false = frozenset(a for a in g.fluents if a not in world.atoms and a not in sensed)
    ct = k_translate(g, known_true, known_false)
    truthful = tuple(a for a in ct.actions
                     if a.origin.kind != "sense" or a.origin.value == (a.origin.action.observe in world.atoms))
    return replace(ct, actions=truthful)


@dataclass(frozen=True)
class Optimum:
    """What ``optimum`` found: ``length`` the optimal length (None: unknown within the limit);
    ``how`` "search" (an optimal search finished) or "bounds" (a plan's cost met a lower bound),
    None where unknown; ``lower`` / ``upper`` the best bounds seen (None: none)."""

    length: int | None
    how: str | None
    lower: int | None
    upper: int | None
    planner: str | None = None  # the stage that gave it


_F_LAYER = re.compile(r"\bf = (\d+)")
_SYMK_BOUND = re.compile(r"\bBOUND: (\d+) <")


def lower_bound(output: str) -> int | None:
    """The best lower bound an optimal search printed before it stopped: for Fast Downward's A*, the
    largest f-value it reached ("f = N": a node of f-value N was expanded, so no plan costs less; the
    first is h of the initial state); for SymK's bidirectional search, its "BOUND: N < M" lines."""
    values = [int(v) for v in _F_LAYER.findall(output)] + [int(v) for v in _SYMK_BOUND.findall(output)]
    return max(values) if values else None


def _config(name: str, task, limit: float) -> FastDownwardConfig:
    config = replace(OPTIMAL_PLANNERS[name], time_limit=limit)
    if config.search and "{patterns}" in config.search:
        config = replace(config, search=config.search.replace("{patterns}", pattern_option(task)))
    return config


def _growing(total: float) -> list[float]:
    """Time limits of A* runs that stop early enough to see a lower bound meet the plan's cost:
    PROBE_SECONDS, then three times the one before, the last one what is left of ``total``
    (each run starts afresh, so at most about half of ``total`` repeats earlier work)."""
    out, left, step = [], total, PROBE_SECONDS
    while left > step * 1.5:
        out.append(step)
        left -= step
        step *= 3
    return out + [left]


def _length(ct, plan) -> int:
    return sum(1 for n in plan if ct.action_named(n).origin.executes)


def _cost(ct, plan) -> int:
    return sum(ct.action_named(n).cost for n in plan)


def optimal_length(world: World, *, time_limit: float = OPTIMAL_TIME_LIMIT,
                   planner: str = DEFAULT_OPTIMAL_PLANNER) -> int | None:
    """The shortest plan with the hidden world known, still doing the sensing the goal needs.

    Every atom but the sensed ones (what is in a cup, drawer or sealed box) starts known;
    sensed atoms start unknown, and each observation action may only return the true value,
    so the plan pays for exactly the observations the goal needs. Returns None when the
    optimum is not found in ``time_limit`` seconds (or the search runs out of memory).
    ``planner`` names one of ``OPTIMAL_PLANNERS`` (``known-*`` search the known-world task
    of ``bklva.evaluation.known_world``, the others its K-translation); without the SymK
    wheel installed the default uses Fast Downward alone. ``optimum`` says how it was found.
    """
    return optimum(world, time_limit=time_limit, planner=planner).length


def optimum(world: World, *, time_limit: float = OPTIMAL_TIME_LIMIT,
            planner: str = DEFAULT_OPTIMAL_PLANNER) -> Optimum:
    """``optimal_length`` with how it was found (``Optimum``).

    "known-bounds" proves an optimum by matching bounds: the cost of a plan of the known-world
    task found by a satisficing search (``UPPER_BOUND_PLANNER``), shortened by
    ``known_world.shorten_plan``, is an upper bound on the optimum; A* with an admissible
    heuristic (``OPTIMAL_PLANNERS["known-bounds"]``) gives lower bounds (``lower_bound``), run
    with growing time limits (``_growing``) to see them early; where they meet, that cost is the
    optimum (every action of the known-world task that executes costs 1,
    the goal steps 0, so a plan's cost is its length). Where A* finishes, its plan is optimal.
    """
    if planner not in OPTIMAL_PLANNERS and planner != "auto":
        raise BklvaError(f"unknown optimal planner {planner!r}: expected auto or one of {', '.join(OPTIMAL_PLANNERS)}")
    g, sensed, known = _known_world(world)
    symk = importlib.util.find_spec("up_symk") is not None
    if planner == "auto" and known is not None:
        first = time_limit * AUTO_LMCUT_SHARE if symk else time_limit
        stages = [("known-bounds", first)] + ([("known-symk", time_limit - first)] if symk else [])
    elif planner == "auto" and not symk:
        stages = [("fd-hmax", time_limit)]  # without SymK, A* with h_max gets the whole limit
    elif planner == "auto":
        first = min(AUTO_FIRST_SECONDS, time_limit)
        stages = [("fd-hmax", first)] + ([("symk", time_limit - first)] if time_limit > first else [])
    else:
        if planner in KNOWN_WORLD and known is None:
            raise BklvaError(f"task {world.task} cannot be written without conditional effects: "
                             f"use an optimal planner other than {planner}")
        stages = [(planner, time_limit)]
    lower = upper = None

    def unsolvable(result):
        raise BklvaError(f"task {world.task} (seed {world.seed}) has no plan even with the world known: "
                         f"{result.status.value}\n{result.output[-1500:]}")

    for name, limit in stages:
        ct = known if name in KNOWN_WORLD else _k_translated(g, world, sensed)
        runs = [limit]
        if name == "known-bounds":
            clock = time.perf_counter()
            up = min(limit * UPPER_BOUND_SHARE, UPPER_BOUND_SECONDS)
            sat = FastDownward(replace(UPPER_BOUND_PLANNER, time_limit=up)).plan(ct)
            if sat.solved:
                plan = [a.name for a in shorten_plan(ct, [ct.action_named(n) for n in sat.plan], budget=up)]
                if _length(ct, plan) == _cost(ct, plan):  # always so here; what makes a cost bound a length
                    upper = _cost(ct, plan) if upper is None else min(upper, _cost(ct, plan))
            elif sat.status is PlanStatus.UNSOLVABLE:
                unsolvable(sat)
            rest = max(limit - (time.perf_counter() - clock), 1.0)
            runs = _growing(rest) if upper is not None else [rest]
        for run_limit in runs:
            result = FastDownward(_config(name, ct, run_limit)).plan(ct)
            if result.solved:
                return Optimum(_length(ct, result.plan), "search", _cost(ct, result.plan), _cost(ct, result.plan), name)
            if result.status not in (PlanStatus.TIMEOUT, PlanStatus.OUT_OF_MEMORY):
                unsolvable(result)
            if ct is known:  # bounds on the known-world task's cost, which is the length
                found = lower_bound(result.output)
                if found is not None:
                    lower = found if lower is None else max(lower, found)
            if lower is not None and upper is not None and lower >= upper:
                return Optimum(upper, "bounds", lower, upper, name)
    return Optimum(None, None, lower, upper, None)


def spl(success: bool, optimal: int | None, executed: int) -> float | None:
    """Success weighted by path length: optimal / max(executed, optimal) for a success, else 0.

    None for a success whose optimum is unknown (its search timed out, or a dataset has
    none): SPL is then not available, which is not the 0 of a failure.
    """
    if not success:
        return 0.0
    if optimal is None:
        return None
    if optimal == 0:
        return 1.0 if executed == 0 else 0.0  # the goal held at the start: only doing nothing is optimal
    return optimal / max(executed, optimal)
