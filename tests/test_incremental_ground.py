"""Grounding a larger object set from an earlier grounding gives the task a fresh grounding gives."""

from dataclasses import replace

from bklva.pddl.ground import _reusable, ground
from bklva.pddl.model import Atom, ContingentTask, Problem
from bklva.tasks import make_world, robot_domain
from bklva.tasks.world import sensed_atoms


def _task(world, keep=None):
    domain = robot_domain()
    sensed = sensed_atoms(world)
    types = {o: t for o, t in world.types.items() if keep is None or o in keep}

    def over(atoms):
        return frozenset(a for a in atoms if all(x in types or x in domain.constants for x in a.args))

    problem = Problem("p", domain.name, types, over(world.atoms - sensed), over(sensed), (), world.goal)
    return ContingentTask(domain, problem, {**domain.constants, **types})


def _check(task, sizes, dropped, schema):
    world = make_world(task, 0, sizes)
    keep = set(world.types) - set(dropped)
    small, big = _task(world, keep), _task(world)
    previous = ground(small)
    assert _reusable(previous, big) is not None
    fresh, extended = ground(big), ground(big, previous=previous)
    assert extended == fresh
    assert [a.name for a in extended.actions] == [a.name for a in fresh.actions]
    # the quantified schemas are ground again: an old action with a forall effect gains the new objects
    quantified = [a for a in extended.actions if a.schema == schema and not set(a.args) & set(dropped)]
    assert quantified and all(any(dropped[0] in e.literal.atom.args for e in a.effects) for a in quantified)


def test_discovered_blocks_extend_the_grounding():
    _check("drawer-cleaning", {"drawers": 3, "objects": 3}, ["block2", "block3"], "opendrawer")


def test_discovered_cups_extend_the_grounding():
    _check("empty-cup-removal", {"cups": 4, "tables": 2}, ["cup4"], "movetohandviewobjectfromtop")


def test_changed_old_facts_are_ground_afresh():
    world = make_world("drawer-cleaning", 0, {"drawers": 2, "objects": 2})
    small = _task(world, set(world.types) - {"block2"})
    big = _task(world)
    extra = Atom("draweropen", ("drawer1",))
    changed = replace(big, problem=replace(big.problem, facts=big.problem.facts | {extra}))
    previous = ground(small)
    assert _reusable(previous, changed) is None  # an old object's fact differs: nothing is reused
    assert ground(changed, previous=previous) == ground(changed)
    retyped = replace(big, problem=replace(big.problem, objects={**big.problem.objects, "block1": "cup"}),
                      objects={**big.objects, "block1": "cup"})
    assert _reusable(previous, retyped) is None
