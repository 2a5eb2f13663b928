"""Short clauses every world of the exact belief satisfies (bklva.belief.implied), and their use by the agent."""

from __future__ import annotations

from itertools import combinations, product

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bklva.agent.contingent import AgentConfig, ContingentAgent, default_planner
from bklva.belief.factored import Factor, FactoredBelief
from bklva.belief.implied import implied_clauses
from bklva.belief.state import Belief, initial_belief
from bklva.compile.ktranslate import k_translate
from bklva.envs.contingent import ContingentSimulator
from bklva.errors import BklvaError
from bklva.pddl.ground import ground
from bklva.pddl.model import Atom, Clause, Literal
from bklva.pddl.reader import load_task
from bklva.planners.fast_downward import FastDownward
from conftest import write

ATOMS = tuple(Atom(n, ()) for n in "abcde")


def holds(c: Clause, w: frozenset[Atom]) -> bool:
    return any((l.atom in w) == l.positive for l in c.literals)


def key(c: Clause) -> frozenset[tuple[Atom, bool]]:
    return frozenset((l.atom, l.positive) for l in c.literals)


def brute_force(worlds, atoms, size: int) -> set[frozenset]:
    """Every clause of 2 to ``size`` literals over the atoms unknown in ``worlds`` that they all satisfy, prime ones only."""
    unknown = [a for a in atoms if len({a in w for w in worlds}) > 1]
    found: set[frozenset] = set()
    for n in range(2, size + 1):
        for chosen in combinations(unknown, n):
            for signs in product((True, False), repeat=n):
                c = Clause("or", tuple(Literal(a, s) for a, s in zip(chosen, signs)))
                if all(holds(c, w) for w in worlds) and not any(k < key(c) for k in found):
                    found.add(key(c))
    return found


XYZ = tuple(Atom(n, ()) for n in "xyz")
worlds_st = st.lists(st.frozensets(st.sampled_from(ATOMS)), min_size=1, max_size=12, unique=True)
xyz_st = st.lists(st.frozensets(st.sampled_from(XYZ)), min_size=1, max_size=8, unique=True)


@given(worlds_st, st.integers(2, 4))
def test_the_clauses_are_the_bounded_prime_implicates(worlds, size):
    belief = Belief(ATOMS, tuple(worlds))
    got = implied_clauses(belief, ATOMS, max_literals=size)
    assert {key(c) for c in got} == brute_force(worlds, ATOMS, size)
    assert [len(c.literals) for c in got] == sorted(len(c.literals) for c in got)


@given(worlds_st, xyz_st)
def test_a_factored_belief_gives_the_clauses_of_its_product(left, right):
    """Two factors over disjoint atoms: the clauses of the product are those of each factor."""
    a, b = ATOMS[:3], XYZ
    left, right = tuple(dict.fromkeys(w & frozenset(a) for w in left)), tuple(right)
    factors = tuple(Factor(frozenset(atoms), ws) for atoms, ws in ((a, left), (b, right)))
    factored = FactoredBelief(a + b, frozenset(), factors, 1000, ())
    full = tuple(l | r for l, r in product(left, right))
    got = implied_clauses(factored, a + b, max_literals=3)
    assert {key(c) for c in got} == brute_force(full, a + b, 3)


def test_only_the_atoms_named_and_nothing_past_the_bounds():
    worlds = (frozenset(), frozenset(ATOMS[:2]))  # a <-> b
    belief = Belief(ATOMS, worlds)
    assert {key(c) for c in implied_clauses(belief, ATOMS)} == {
        frozenset({(ATOMS[0], True), (ATOMS[1], False)}), frozenset({(ATOMS[0], False), (ATOMS[1], True)})}
    assert implied_clauses(belief, ATOMS[1:]) == ()  # b alone: unknown, in no clause
    assert len(implied_clauses(belief, ATOMS, max_clauses=1)) == 1
    assert implied_clauses(belief, ATOMS, max_work=0) == ()


# Sensing s tells which way to win, but only through two clauses each: s implies p (with q
# either way), not-s implies r. The K-translation, one clause at a time, never learns p or r;
# the implied clauses (not s or p) and (s or r) give it the plan "sense s, then win".
DOMAIN = """(define (domain split)
  (:predicates (s) (p) (q) (r) (done))
  (:action sense-s :observe (s))
  (:action win-p :precondition (p) :effect (done))
  (:action win-r :precondition (r) :effect (done)))
"""
PROBLEM = """(define (problem split-1) (:domain split)
  (:init (unknown (s)) (unknown (p)) (unknown (q)) (unknown (r))
    (or (not (s)) (p) (q)) (or (not (s)) (p) (not (q)))
    (or (s) (r) (q)) (or (s) (r) (not (q))))
  (:goal (done)))
"""


@pytest.fixture
def split(tmp_path):
    task, _ = load_task(write(tmp_path, "d.pddl", DOMAIN), write(tmp_path, "p.pddl", PROBLEM))
    return ground(task)


def test_the_translation_infers_through_implied_clauses(split):
    belief = initial_belief(split)
    clauses = implied_clauses(belief, split.fluents, max_literals=2)
    s, p, r = (Atom(n, ()) for n in "spr")
    assert {frozenset({(s, False), (p, True)}), frozenset({(s, True), (r, True)})} <= {key(c) for c in clauses}
    planner = FastDownward(default_planner())
    plain = planner.plan(k_translate(split, belief.known_true, belief.known_false))
    assert not plain.solved
    helped = planner.plan(k_translate(split, belief.known_true, belief.known_false, implied=clauses))
    assert helped.solved and len([n for n in helped.plan if "infer" not in n]) == 2


@pytest.mark.parametrize("world", [{"s", "p"}, {"r"}, {"s", "p", "q", "r"}])
def test_the_agent_solves_with_implied_clauses_only(split, world):
    hidden = frozenset(Atom(n, ()) for n in world)
    planner = FastDownward(default_planner())
    off = ContingentAgent(split, planner, AgentConfig(translation="k", implied_literals=0)).run(ContingentSimulator(split, hidden))
    on = ContingentAgent(split, planner, AgentConfig(translation="k")).run(ContingentSimulator(split, hidden))
    assert not off.solved and "unsolvable" in off.reason
    assert on.solved and [c.translation for c in on.calls][:2] == ["k", "implied"]


def test_a_clause_over_changed_atoms_is_refused(split):
    done = Atom("done", ())
    with pytest.raises(ValueError, match="no action changes"):
        k_translate(split, (), (), implied=[Clause("or", (Literal(done), Literal(Atom("p", ()))))])


def test_the_length_is_checked():
    with pytest.raises(BklvaError):
        AgentConfig(implied_literals=9)
