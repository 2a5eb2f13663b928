"""Success, optimal length and SPL for the robot tasks."""

from __future__ import annotations

from dataclasses import replace

from bklva.compile.ktranslate import k_translate
from bklva.errors import BklvaError
from bklva.pddl.ground import ground
from bklva.pddl.model import ContingentTask, Problem
from bklva.planners.fast_downward import FastDownward, FastDownwardConfig, PlanStatus
from bklva.tasks import robot_domain
from bklva.tasks.world import World, sensed_atoms

OPTIMAL_SEARCH = "astar(hmax())"  # admissible and, unlike LM-cut, handles conditional effects


def optimal_length(world: World, *, time_limit: float = 30.0) -> int | None:
    """The shortest plan with the hidden world known, still doing the sensing the goal needs.

    Every atom but the sensed ones (what is in a cup, drawer or sealed box) starts known;
    sensed atoms start unknown, and each observation action may only return the true value,
    so the plan pays for exactly the observations the goal needs. Returns None when the
    optimal search does not finish in ``time_limit`` seconds.
    """
    domain = robot_domain()
    problem = Problem(f"{world.task}-{world.seed}", domain.name, world.types, world.atoms, frozenset(), (), world.goal)
    task = ContingentTask(domain, problem, {**domain.constants, **world.types})
    sensed = frozenset() if world.fully_observable else sensed_atoms(world)
    g = ground(replace(task, problem=replace(problem, facts=world.atoms - sensed, unknown=sensed)))
    known_true = frozenset(a for a in g.fluents if a in world.atoms and a not in sensed)
    known_false = frozenset(a for a in g.fluents if a not in world.atoms and a not in sensed)
    ct = k_translate(g, known_true, known_false)
    truthful = tuple(a for a in ct.actions
                     if a.origin.kind != "sense" or a.origin.value == (a.origin.action.observe in world.atoms))
    ct = replace(ct, actions=truthful)
    result = FastDownward(FastDownwardConfig(alias=None, search=OPTIMAL_SEARCH, time_limit=time_limit)).plan(ct)
    if result.status is PlanStatus.TIMEOUT:
        return None
    if not result.solved:
        raise BklvaError(f"task {world.task} (seed {world.seed}) has no plan even with the world known: "
                         f"{result.status.value}\n{result.output[-1500:]}")
    return sum(1 for n in result.plan if ct.action_named(n).origin.executes)


def spl(success: bool, optimal: int | None, executed: int) -> float:
    """Success weighted by path length: optimal / max(executed, optimal) for a success, else 0."""
    if not success or optimal is None:
        return 0.0
    if optimal == 0:
        return 1.0 if executed == 0 else 0.0  # the goal held at the start: only doing nothing is optimal
    return optimal / max(executed, optimal)
