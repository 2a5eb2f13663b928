"""Grounding, the dynamics, and the worlds an initial belief allows."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bklva.belief.state import Belief
from bklva.belief.worlds import enumerate_worlds, iter_satisfies, sample_world
from bklva.pddl.ground import GroundAction, GroundEffect, apply, ground
from bklva.pddl.model import TRUE, Atom, Clause, Literal
from bklva.pddl.reader import load_task
from conftest import CLG, clg_instances, hidden_file, instance_id, needs_clg, write
from fuzz import no_hang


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


# --------------------------------------------------------------------------- the BDD worlds against a plain search

def reference_worlds(atoms, clauses, limit):
    """The worlds by the depth-first search bklva used before its BDDs (true before false, atoms in
    order, unit propagation as ``sample_world`` does): the order every belief's worlds must keep."""
    from bklva.belief.worlds import _Clauses

    cs = _Clauses(atoms, clauses)
    n = len(cs.atoms)
    assign = [None] * n
    out = []
    trail = []
    for lits, _ in cs.constraints:
        if not lits:
            return []
        if len(lits) == 1:
            var, val = lits[0]
            if assign[var] is None:
                assign[var] = 1 if val else 0
                trail.append(var)
            elif (assign[var] == 1) != val:
                return []
    if not cs.propagate(assign, trail, 0):
        return []

    def search(i):
        while i < n and assign[i] is not None:
            i += 1
        if i == n:
            out.append(frozenset(cs.atoms[j] for j in range(n) if assign[j] == 1))
            return len(out) <= limit
        for val in (1, 0):
            trail2 = [i]
            assign[i] = val
            ok = cs.propagate(assign, trail2, 0)
            stop = ok and not search(i + 1)
            for v in trail2:
                assign[v] = None
            if stop:
                return False
        return True

    return out if search(0) else None


def _generate_module():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "generate.py"
    spec = importlib.util.spec_from_file_location("bklva_generate_benchmark", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _generated(tmp_path, *args):
    gen = _generate_module()
    out = tmp_path / "_".join(args)
    assert gen.main([*args, "--out", str(out)]) == 0
    task, _ = load_task(out / "d.pddl", out / "p.pddl", out / "hidden.pddl")
    return task


@needs_clg
@pytest.mark.parametrize("folder", clg_instances(), ids=instance_id)
def test_bdd_worlds_are_the_searched_worlds_in_their_order(folder):
    from bklva.belief.factored import components
    from bklva.belief.worlds import world_space

    task, _ = load_task(folder / "d.pddl", folder / "p.pddl", hidden_file(folder))
    g = ground(task)
    space = world_space(g.uncertain, g.clauses)
    parts = components(g.uncertain, g.clauses)
    assert [p.atoms for p in space.parts] == [atoms for atoms, _ in parts]
    for i, (atoms, clauses) in enumerate(parts):
        expected = reference_worlds(atoms, clauses, 10**5)
        assert space.part_worlds(i) == expected and space.parts[i].count == len(expected)
    if space.count <= 2_000:  # the whole set, by the plain search
        assert enumerate_worlds(g.uncertain, g.clauses, 10**5) == reference_worlds(g.uncertain, g.clauses, 10**5)
        assert Belief.initial(g).worlds == tuple(sorted({g.initial_state(h) for h in
                                                        enumerate_worlds(g.uncertain, g.clauses, 10**5)}, key=sorted))


literal_sets = st.lists(st.tuples(st.integers(0, 7), st.booleans()), min_size=1, max_size=4)  # the reader refuses empty clauses


@settings(max_examples=200)
@given(st.integers(1, 8), st.lists(st.tuples(st.sampled_from(["oneof", "or"]), literal_sets), max_size=6),
       st.integers(0, 40), st.sets(st.integers(0, 7)))
def test_bdd_worlds_match_the_search_on_any_clauses(n, raw, limit, fact_ids):
    from bklva.belief.state import _in_order
    from bklva.belief.worlds import WorldSpace

    atoms = [A("x", str(i)) for i in range(n)]
    clauses = [Clause(kind, tuple(Literal(atoms[i % n], pos) for i, pos in lits)) for kind, lits in raw]
    with no_hang():
        space = WorldSpace(atoms, clauses)
        expected = reference_worlds(atoms, clauses, 1 << n)
        assert space.count == len(expected)
        assert space.worlds(limit) == (expected if len(expected) <= limit else None)
        assert space.worlds(1 << n) == expected
        # the belief's order of states, with known facts beside the uncertain atoms
        facts = frozenset(A("f", str(i)) for i in fact_ids) | frozenset(atoms[i] for i in fact_ids if i < n // 2)
        got = _in_order(space.atoms, space.masks(1 << n), facts)
        assert got == tuple(sorted({facts | w for w in expected}, key=sorted))


def test_many_worlds_are_counted_not_enumerated(tmp_path):
    from bklva.belief.state import LiteralBelief, initial_belief
    from bklva.belief.worlds import world_space

    # 10 x 10 wumpus world, 8 pairs: each hazard is a wumpus, a pit or both, 6**8 worlds
    g = ground(_generated(tmp_path, "wumpus", "--size", "10", "--hidden", "2"))
    with no_hang():
        assert world_space(g.uncertain, g.clauses).count == 6**8
        assert enumerate_worlds(g.uncertain, g.clauses, 100_000) is None
        b = initial_belief(g)
    assert isinstance(b, LiteralBelief)
    assert initial_belief(g) is b  # the check's belief is the agent's


@needs_clg
@pytest.mark.parametrize("args,bundled", [
    ("wumpus --size 5", "wumpus/wumpus05"), ("doors --size 5", "doors/doors5"), ("doors --size 7", "doors/doors7"),
    ("colorballs --size 2 --balls 2", "colorballs/colorballs-02-2"), ("colorballs --size 3 --balls 2", "colorballs/colorballs-03-2"),
    ("colorballs --size 4 --balls 1", "colorballs/colorballs-04-1"), ("ebtcs --size 10", "ebtcs/ebtcs-10"),
    ("localize --size 5", "localize/localize5"), ("localize --size 7", "localize/localize7")], ids=lambda x: str(x))
def test_generated_instances_have_the_bundled_shape(tmp_path, args, bundled):
    folder = CLG / bundled
    mine = _generated(tmp_path, *args.split(), "--hidden", "1000")
    theirs, _ = load_task(folder / "d.pddl", folder / "p.pddl", hidden_file(folder))
    a, b = ground(mine), ground(theirs)

    def actions(g):  # localize lists its conditional effects in another order
        return [(x.name, x.precondition, x.observe, frozenset(x.effects)) for x in g.actions]

    assert (actions(a), a.fluents, a.facts, a.uncertain, a.goal) == (actions(b), b.fluents, b.facts, b.uncertain, b.goal)
    assert {(c.kind, frozenset(c.literals)) for c in a.clauses} == {(c.kind, frozenset(c.literals)) for c in b.clauses}
    if theirs.problem.hidden:
        assert [h.atoms for h in mine.problem.hidden][:len(theirs.problem.hidden)] == [
            h.atoms for h in theirs.problem.hidden]


def test_generator_refuses_sizes_it_cannot_make(tmp_path, capsys):
    gen = _generate_module()
    assert gen.main(["wumpus", "--size", "6", "--pairs", "5", "--out", str(tmp_path / "x")]) == 2
    assert "takes --pairs from 1 to 4" in capsys.readouterr().err
    assert gen.main(["doors", "--size", "5", "--pairs", "2", "--out", str(tmp_path / "y")]) == 2
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


# --------------------------------------------------------------------------- grounding through the index of rigid atoms

IDX_DOMAIN = """(define (domain hops)
  (:types spot other)
  (:predicates (link ?a ?b - spot) (at ?a - spot) (mark ?o - other ?a - spot))
  (:action hop :parameters (?a ?b - spot) :precondition (and (at ?a) (link ?a ?b))
     :effect (and (not (at ?a)) (at ?b)))
  (:action tag :parameters (?a - spot ?o - other) :precondition (and (at ?a) (mark ?o ?a)) :effect (and)))
"""
IDX_PROBLEM = """(define (problem hops-1) (:domain hops)
  (:objects s1 s2 s3 s4 - spot o1 o2 - other)
  (:init (at s1) (link s1 s2) (link s2 s3) (link s3 s1) (link s4 s4) (mark o2 s1)
     (oneof (link s1 s4) (link s2 s4)) (unknown (mark o1 s3)))
  (:goal (at s3)))
"""


def test_rigid_preconditions_ground_through_the_index(tmp_path):
    task, _ = load_task(write(tmp_path, "d.pddl", IDX_DOMAIN), write(tmp_path, "p.pddl", IDX_PROBLEM))
    g = ground(task)
    names = [a.name for a in g.actions]
    # known links, uncertain ones (kept: the precondition reads them), never the known-false ones
    hops = [n for n in names if n.startswith("(hop")]
    assert hops == ["(hop s1 s2)", "(hop s1 s4)", "(hop s2 s3)", "(hop s2 s4)", "(hop s3 s1)", "(hop s4 s4)"]
    assert [n for n in names if n.startswith("(tag")] == ["(tag s1 o2)", "(tag s3 o1)"]
    assert A("link", "s1", "s4") in g.uncertain


def test_a_part_of_thousands_of_atoms():
    from bklva.belief.worlds import WorldSpace

    atoms = [A("at", f"c{i:04d}") for i in range(3000)]
    space = WorldSpace(atoms, [Clause("oneof", tuple(Literal(a) for a in atoms))])
    with no_hang():
        assert space.count == 3000
        assert space.worlds(3000) == [frozenset({a}) for a in atoms]  # the first atom true first


def test_defined_atoms_listed_first_keep_the_bdd_narrow():
    """Atoms each defined by a few others (a sensed condition's atom, LW1's minesweeper counts),
    listed before the atoms they read: the order keeps the BDD narrow (40 inputs, 39 atoms each
    the "and" of two neighbours, 2**40 worlds), and the worlds are those the plain search finds."""
    from bklva.belief.worlds import WorldSpace, _local_order

    xs = [A("x", f"{i:02d}") for i in range(40)]
    hs = [A("h", f"{i:02d}") for i in range(39)]
    clauses = []
    for h, a, b in zip(hs, xs, xs[1:]):
        clauses += [Clause("or", (Literal(h, False), Literal(a))), Clause("or", (Literal(h, False), Literal(b))),
                    Clause("or", (Literal(h), Literal(a, False), Literal(b, False)))]
    atoms = hs[::-1] + xs[::-1]
    assert sorted(_local_order(atoms, clauses)) == list(range(len(atoms)))
    with no_hang():
        space = WorldSpace(atoms, clauses)
        assert space.count == 2 ** 40
        assert len(space.bdd) < 2000  # a frontier of a few atoms at every level
    small = atoms[:3] + atoms[-4:]  # h38, h37, h36 over x39 ... x36
    cs = [c for c in clauses if all(l.atom in small for l in c.literals)]
    assert WorldSpace(small, cs).worlds(1 << 7) == reference_worlds(small, cs, 1 << 7)


def _prefix_tests(n):
    """A row of ``n`` points, one of them the secret, and per point p a test "the secret is before
    p": its answer defined as the disjunction of the points before it (LW1's binary search)."""
    ss = [A("secret", f"p{i}") for i in range(n)]
    ts = [A("test", f"p{i}") for i in range(1, n)]
    clauses = [Clause("oneof", tuple(Literal(s) for s in ss))]
    for p, t in enumerate(ts, start=1):
        clauses.append(Clause("or", (Literal(t, False), *(Literal(s) for s in ss[:p]))))
        clauses += [Clause("or", (Literal(s, False), Literal(t))) for s in ss[:p]]
    return ss, ts, clauses


def test_atoms_defined_by_others_follow_their_inputs_where_the_frontier_order_is_too_dear():
    """Where the frontier order would cost too much (a large oneof), the atoms defined as the
    disjunction of others are placed right after their last input, the inputs feeding most
    definitions first: the tests alternate with the points, and the BDD has a few nodes per atom."""
    from unittest import mock

    from bklva.belief import worlds

    ss, ts, clauses = _prefix_tests(48)
    atoms = sorted(ts, key=str) + sorted(ss, key=str)  # tests first, points in the order of their names
    index = {a: i for i, a in enumerate(atoms)}
    defined = worlds._or_definitions(atoms, clauses, index)
    assert {atoms[x]: sorted(atoms[v] for v in vs) for x, vs in defined.items()} == {
        t: sorted(ss[:p]) for p, t in enumerate(ts, start=1)}
    with mock.patch.object(worlds, "_ORDER_WORK", -1), no_hang():
        order = [atoms[i] for i in worlds._local_order(atoms, clauses)]
        assert order == [x for s, t in zip(ss, ts + [None]) for x in (s, t) if x is not None]
        space = worlds.WorldSpace(atoms, clauses)
        assert space.count == 48 and len(space.bdd) < 5 * len(atoms)
        assert space.worlds(48) == reference_worlds(atoms, clauses, 48)
    assert worlds._or_definitions(atoms, clauses[:-1], index) != defined  # one "before" clause missing


@settings(max_examples=150)
@given(st.integers(2, 7), st.lists(st.tuples(st.integers(0, 6), literal_sets), max_size=3),
       st.lists(st.tuples(st.sampled_from(["oneof", "or"]), literal_sets), max_size=4))
def test_bdd_worlds_with_defined_atoms_in_the_planned_order(n, defs, raw):
    """Random clause sets with atoms defined as disjunctions of others, built in the order planned
    from the definitions (forced here by a zero frontier budget): the worlds of the plain search."""
    from unittest import mock

    from bklva.belief import worlds

    atoms = [A("x", str(i)) for i in range(n)]
    clauses = [Clause(kind, tuple(Literal(atoms[i % n], pos) for i, pos in lits)) for kind, lits in raw]
    for x, lits in defs:
        out = atoms[x % n]
        ins = [Literal(atoms[i % n], pos) for i, pos in lits if atoms[i % n] != out]
        if ins:
            clauses.append(Clause("or", (Literal(out, False), *ins)))
            clauses += [Clause("or", (Literal(l.atom, not l.positive), Literal(out))) for l in ins]
    with mock.patch.object(worlds, "_ORDER_WORK", -1), no_hang():
        space = worlds.WorldSpace(atoms, clauses)
        expected = reference_worlds(atoms, clauses, 1 << n)
        assert space.count == len(expected)
        assert space.worlds(1 << n) == expected
