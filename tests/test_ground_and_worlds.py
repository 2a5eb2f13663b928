"""Grounding, the dynamics, and the worlds an initial belief allows."""

from __future__ import annotations

import numpy as np
import pytest

from bklva.belief.state import Belief
from bklva.belief.worlds import enumerate_worlds, iter_satisfies, sample_world
from bklva.pddl.ground import GroundAction, GroundEffect, apply, ground
from bklva.pddl.model import TRUE, Atom, Clause, Literal
from bklva.pddl.reader import load_task


def A(*xs):
    return Atom(xs[0], tuple(xs[1:]))


def test_rigid_known_atoms_are_folded_away(fetch_paths):
    task, _ = load_task(*fetch_paths)
    g = ground(task)
    assert not any(a.pred in ("connected", "lab") for a in g.fluents)
    # Only moves along corridors survive grounding.
    moves = sorted(a.name for a in g.actions if a.schema == "move")
    assert "(move hall kitchen)" in moves and "(move kitchen office)" not in moves
    # The conditional effect (when (lab ?r) ...) is folded: unconditional in the lab, gone elsewhere.
    drop_lab = g.by_name["(drop cup lab)"]
    assert GroundEffect((), Literal(A("delivered", "cup"))) in drop_lab.effects
    assert not any(e.literal.atom.pred == "delivered" for e in g.by_name["(drop cup hall)"].effects)


def test_uncertain_rigid_atoms_stay_fluents(fetch_paths):
    task, _ = load_task(*fetch_paths)
    g = ground(task)
    assert A("in", "cup", "kitchen") in g.fluents
    assert set(g.uncertain) == {A("light-on", "kitchen"), A("light-on", "store"),
                                A("in", "cup", "kitchen"), A("in", "cup", "office"), A("in", "cup", "store")}


def test_adds_win_over_deletes_and_conditions_read_the_old_state():
    p, q = A("p"), A("q")
    act = GroundAction("x", (), TRUE, (
        GroundEffect((), Literal(p, False)),
        GroundEffect((), Literal(p, True)),
        GroundEffect((Literal(p, False),), Literal(q, True)),
    ), None)
    assert apply(act, frozenset()) == {p, q}
    assert apply(act, frozenset({p})) == {p}


def test_oneof_and_or_models():
    a, b, c = A("a"), A("b"), A("c")
    oneof = Clause("oneof", (Literal(a), Literal(b), Literal(c)))
    assert sorted(map(sorted, enumerate_worlds([a, b, c], [oneof], 100))) == [[a], [b], [c]]
    either = Clause("or", (Literal(a), Literal(b, False)))
    worlds = enumerate_worlds([a, b], [either], 100)
    assert len(worlds) == 3 and frozenset({b}) not in worlds
    assert enumerate_worlds([a, b, c], [], 7) is None  # 8 models > limit 7


def test_sampled_worlds_satisfy_the_clauses():
    atoms = [A("x", str(i)) for i in range(12)]
    clauses = [Clause("oneof", tuple(Literal(x) for x in atoms[:6])),
               Clause("or", (Literal(atoms[6]), Literal(atoms[7]))),
               Clause("or", (Literal(atoms[7], False), Literal(atoms[8], False)))]
    rng = np.random.default_rng(3)
    for _ in range(50):
        w = sample_world(atoms, clauses, rng)
        assert not list(iter_satisfies(w, clauses))


def test_belief_knows_what_every_world_agrees_on(fetch_paths):
    task, _ = load_task(*fetch_paths)
    g = ground(task)
    b = Belief.initial(g)
    assert len(b) == 12  # 3 cup rooms x 2 x 2 lights
    assert b.value(A("at", "hall")) is True and b.value(A("in", "cup", "kitchen")) is None
    b2 = b.observe(A("in", "cup", "office"), False)
    assert len(b2) == 8 and b2.value(A("in", "cup", "office")) is False
    b3 = b2.observe(A("in", "cup", "store"), False)
    assert b3.value(A("in", "cup", "kitchen")) is True  # the oneof does the rest


def test_literal_belief_propagates_invariant_clauses(fetch_paths):
    from bklva.belief.state import LiteralBelief, initial_belief

    task, _ = load_task(*fetch_paths)
    g = ground(task)
    from bklva.belief.factored import FactoredBelief

    # past 5 worlds, the lights and the cup are tracked part by part; past 1, as known literals
    assert isinstance(initial_belief(g, max_worlds=5), FactoredBelief)
    assert isinstance(initial_belief(g, max_worlds=1), LiteralBelief)
    b = LiteralBelief.initial(g)
    assert b.value(A("at", "hall")) is True and b.value(A("light-on", "office")) is False
    assert b.value(A("light-on", "kitchen")) is None
    b = b.progress(g.by_name["(move hall kitchen)"])
    assert b.value(A("at", "kitchen")) is True and b.value(A("at", "hall")) is False
    b = b.progress(g.by_name["(switch-on kitchen)"])
    assert b.knows(g.by_name["(look cup kitchen)"].precondition)


def test_literal_belief_unit_propagation_and_contradiction():
    from bklva.belief.state import LiteralBelief
    from bklva.errors import BeliefError

    a, b_, c = A("a"), A("b"), A("c")
    clause = Clause("oneof", (Literal(a), Literal(b_), Literal(c)))
    bel = LiteralBelief((a, b_, c), frozenset(), frozenset(), (clause,))
    bel = bel.observe(a, False).observe(b_, False)
    assert bel.value(c) is True
    with pytest.raises(BeliefError):
        bel.observe(c, False)
