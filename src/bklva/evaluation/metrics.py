"""Success, optimal length and SPL for the robot tasks."""

from __future__ import annotations

import importlib.util
from dataclasses import replace

from bklva.compile.ktranslate import k_translate
from bklva.errors import BklvaError
from bklva.evaluation.known_world import known_world_task
from bklva.pddl.ground import ground
from bklva.pddl.model import ContingentTask, Problem
from bklva.planners.fast_downward import FastDownward, FastDownwardConfig, PlanStatus
from bklva.tasks import robot_domain
from bklva.tasks.world import World, sensed_atoms

OPTIMAL_SEARCH = "astar(hmax())"  # admissible and, unlike LM-cut, handles conditional effects

# Optimal planners. The K-translation of the known world has conditional effects and axioms,
# which only A* with h_max / blind search and SymK handle; the known-world task written without
# them (``bklva.evaluation.known_world``) admits LM-cut. Measured on the scaling tasks
# (benchmarks/scaling.py, docs/scaling.md): A* with LM-cut on the known-world task solves in
# well under a second what the K-translation's searches needed most of a minute for (4 drawers,
# 8 cups) and reaches 16 cups; SymK's bidirectional symbolic search (on the task as Fast
# Downward's translator writes it, with mutex groups) solves some sizes LM-cut does not
# (6 drawers). So the default, "auto", runs LM-cut on the known-world task for two thirds of
# the limit, then SymK on it for the rest; where the task cannot be written without conditional
# effects, A* with h_max on the K-translation for a few seconds, then SymK on it.
OPTIMAL_PLANNERS = {
    "symk": FastDownwardConfig(planner="symk", alias=None, search="sym_bd()", via="pddl"),
    "fd-hmax": FastDownwardConfig(alias=None, search=OPTIMAL_SEARCH, via="sas"),
    "fd-blind": FastDownwardConfig(alias=None, search="astar(blind())", via="sas"),
    "known-lmcut": FastDownwardConfig(alias=None, search="astar(lmcut())", via="sas"),
    "known-symk": FastDownwardConfig(planner="symk", alias=None, search="sym_bd()", via="pddl"),
}
KNOWN_WORLD = ("known-lmcut", "known-symk")  # the planners that search the known-world task
DEFAULT_OPTIMAL_PLANNER = "auto"
AUTO_FIRST_SECONDS = 5.0  # "auto" on the K-translation: A* with h_max first (fast on small tasks), SymK with the rest
AUTO_LMCUT_SHARE = 2 / 3  # "auto" on the known-world task: LM-cut's share of the limit, SymK the rest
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


def optimal_length(world: World, *, time_limit: float = OPTIMAL_TIME_LIMIT,
                   planner: str = DEFAULT_OPTIMAL_PLANNER) -> int | None:
    """The shortest plan with the hidden world known, still doing the sensing the goal needs.

    Every atom but the sensed ones (what is in a cup, drawer or sealed box) starts known;
    sensed atoms start unknown, and each observation action may only return the true value,
    so the plan pays for exactly the observations the goal needs. Returns None when the
    optimal search does not finish in ``time_limit`` seconds (or runs out of memory).
    ``planner`` names one of ``OPTIMAL_PLANNERS`` (``known-*`` search the known-world task
    of ``bklva.evaluation.known_world``, the others its K-translation); without the SymK
    wheel installed the default uses Fast Downward alone.
    """
    if planner not in OPTIMAL_PLANNERS and planner != "auto":
        raise BklvaError(f"unknown optimal planner {planner!r}: expected auto or one of {', '.join(OPTIMAL_PLANNERS)}")
    g, sensed, known = _known_world(world)
    symk = importlib.util.find_spec("up_symk") is not None
    if planner == "auto" and known is not None:
        first = time_limit * AUTO_LMCUT_SHARE if symk else time_limit
        stages = [("known-lmcut", first)] + ([("known-symk", time_limit - first)] if symk else [])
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
    result = ct = None
    for name, limit in stages:
        ct = known if name in KNOWN_WORLD else _k_translated(g, world, sensed)
        result = FastDownward(replace(OPTIMAL_PLANNERS[name], time_limit=limit)).plan(ct)
        if result.status not in (PlanStatus.TIMEOUT, PlanStatus.OUT_OF_MEMORY):
            break
    else:
        return None
    if not result.solved:
        raise BklvaError(f"task {world.task} (seed {world.seed}) has no plan even with the world known: "
                         f"{result.status.value}\n{result.output[-1500:]}")
    return sum(1 for n in result.plan if ct.action_named(n).origin.executes)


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
