"""The known-world task without conditional effects has the K-translation's optimum."""

import pytest

from bklva.evaluation.metrics import _known_world, optimal_length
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
