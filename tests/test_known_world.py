"""The known-world task without conditional effects has the K-translation's optimum."""

import re

import pytest

from bklva.evaluation.known_world import MAX_PATTERN, _replay, disjoint_patterns, sas_variables, shorten_plan
from bklva.evaluation.metrics import UPPER_BOUND_PLANNER, _known_world, lower_bound, optimal_length, optimum
from bklva.planners.fast_downward import FastDownward
from bklva.planners.sas import write_sas
from bklva.tasks import make_world

CASES = [("drawer-cleaning", {"drawers": 2, "objects": 3}), ("empty-cup-removal", {"cups": 4, "tables": 2}),
         ("sort-weight", None), ("cup-pick-place", None)]


@pytest.mark.parametrize("task,sizes", CASES)
def test_the_known_world_task_has_the_k_translations_optimum(task, sizes):
    for seed in (0, 1):
        world = make_world(task, seed, sizes)
        _, _, known = _known_world(world)
        assert known is not None and not known.axioms
        assert all(not e.condition for a in known.actions for e in a.effects)  # what LM-cut needs
        assert optimal_length(world, planner="known-lmcut") == optimal_length(world, planner="fd-hmax")


def test_observing_counts_and_only_the_true_outcome_exists():
    world = make_world("drawer-cleaning", 0, {"drawers": 2, "objects": 1})
    _, sensed, known = _known_world(world)
    looks = [a for a in known.actions if a.origin.kind == "sense"]
    assert looks and all(a.origin.value == (a.origin.action.observe in world.atoms) for a in looks)
    assert {a.origin.action.observe for a in looks} <= sensed


SMALL = [("drawer-cleaning", {"drawers": n, "objects": n}) for n in (1, 2, 4)] + \
        [("empty-cup-removal", {"cups": n, "tables": 2}) for n in (2, 4, 8)]


@pytest.mark.parametrize("task,sizes", SMALL)
def test_pattern_databases_and_bounds_give_lmcuts_optimum(task, sizes):
    for seed in (0, 1, 2):
        world = make_world(task, seed, sizes)
        best = optimal_length(world, planner="known-lmcut")
        assert best is not None
        assert optimal_length(world, planner="known-pdb") == best
        found = optimum(world, planner="known-bounds")
        assert found.length == best and found.lower <= best <= found.upper
        assert optimal_length(world) == best  # "auto"


def test_disjoint_patterns_hold_goal_fluents_once_each():
    world = make_world("drawer-cleaning", 1, {"drawers": 16, "objects": 16})
    _, _, known = _known_world(world)
    patterns = disjoint_patterns(known)
    flat = [f for p in patterns for f in p]
    assert len(flat) == len(set(flat)) and all(len(p) <= MAX_PATTERN for p in patterns)
    assert {f for f, _ in known.goal} <= set(flat)  # every goal fluent in some pattern
    # the variables named are those of the SAS+ file written for the task
    names = re.findall(r"begin_variable\nvar(\d+)\n-?\d+\n2\nNegatedAtom (\S+)\(\)", write_sas(known))
    var = sas_variables(known)
    assert {int(i): n for i, n in names} == {i: known.fluents[f] for f, i in var.items()}


def test_an_optimum_proven_by_matching_bounds():
    # 32 cups: A* does not finish in minutes (it expands the orders of looking at the cups), but
    # the plan shortened to look at every cup before walking to the bin costs h(initial state)
    world = make_world("empty-cup-removal", 0, {"cups": 32, "tables": 2})
    found = optimum(world, planner="known-bounds", time_limit=60)
    assert found.how == "bounds" and found.length == found.lower == found.upper == 89


def test_shortening_keeps_a_plan_and_never_lengthens_it():
    world = make_world("empty-cup-removal", 1, {"cups": 8, "tables": 2})
    _, _, known = _known_world(world)
    plan = FastDownward(UPPER_BOUND_PLANNER).plan(known).plan
    actions = [known.action_named(n) for n in plan]
    short = shorten_plan(known, actions)
    assert sum(a.cost for a in short) <= sum(a.cost for a in actions)
    assert _replay(known, short) == short  # every action applies and the goal holds
    assert sum(a.cost for a in short) >= optimal_length(world, planner="known-lmcut")


def test_lower_bounds_read_from_a_search_log():
    log = "[t=0.1s] f = 40, 1 evaluated, 0 expanded\n[t=0.2s] f = 42, 9 evaluated\nBOUND: 44 < 60, total time: 3s\n"
    assert lower_bound(log) == 44
    assert lower_bound("Initial heuristic value for lmcut: 40") is None
