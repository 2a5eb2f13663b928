"""Sensing on the way (bklva.agent.lookahead): an observation the plan does not ask for is made
where it can show that the plan is lost, and not where it cannot."""

from __future__ import annotations

import math

import pytest

from bklva.agent.contingent import AgentConfig, ContingentAgent
from bklva.agent.lookahead import failure_points, most_informative, worth_sensing
from bklva.belief.state import Belief
from bklva.compile.classical import Origin
from bklva.envs.contingent import ContingentSimulator
from bklva.evaluation.verify import verify_run
from bklva.pddl.ground import ground
from bklva.pddl.model import Atom
from bklva.pddl.reader import load_task
from bklva.planners.fast_downward import FastDownward
from conftest import write

# A short way to the goal through a door that may be blocked (seen only at the door), a long
# way that is always open, and a sign at the start that tells whether the door is blocked.
DOMAIN = """(define (domain corridor)
  (:types cell)
  (:predicates (at ?c - cell) (adj ?a ?b - cell) (door ?a ?b - cell) (blocked) (clue) (home ?c - cell))
  (:action go :parameters (?a ?b - cell) :precondition (and (at ?a) (adj ?a ?b)) :effect (and (not (at ?a)) (at ?b)))
  (:action pass :parameters (?a ?b - cell) :precondition (and (at ?a) (door ?a ?b) (not (blocked)))
     :effect (and (not (at ?a)) (at ?b)))
  (:action try-door :parameters (?a ?b - cell) :precondition (and (at ?a) (door ?a ?b)) :observe (blocked))
  (:action read-sign :parameters (?c - cell) :precondition (and (at ?c) (home ?c)) :observe (clue)))
"""
PROBLEM = """(define (problem corridor-1) (:domain corridor)
  (:objects s a1 a2 a3 g b1 b2 b3 b4 b5 b6 b7 - cell)
  (:init (at s) (home s)
    (adj s a1) (adj a1 s) (adj a1 a2) (adj a2 a1) (adj a2 a3) (adj a3 a2) (door a3 g)
    (adj s b1) (adj b1 s) (adj b1 b2) (adj b2 b3) (adj b3 b4) (adj b4 b5) (adj b5 b6) (adj b6 b7) (adj b7 g)
    (unknown (blocked)) (unknown (clue)) {clauses})
  (:goal (at g)))
"""
TIED = "(or (not (clue)) (blocked)) (or (clue) (not (blocked)))"  # the sign tells the truth
BLOCKED, CLUE = Atom("blocked", ()), Atom("clue", ())


def corridor(tmp_path, clauses: str = TIED):
    task, _ = load_task(write(tmp_path, "d.pddl", DOMAIN), write(tmp_path, "p.pddl", PROBLEM.format(clauses=clauses)))
    return ground(task)


def short_way(g):
    """The optimistic plan: walk to the door, see it open, pass."""
    names = ["(go s a1)", "(go a1 a2)", "(go a2 a3)"]
    plan = [Origin("act", g.by_name[n]) for n in names]
    return plan + [Origin("sense", g.by_name["(try-door a3 g)"], False), Origin("act", g.by_name["(pass a3 g)"])]


def test_the_plan_fails_where_its_assumption_does_after_its_walk(tmp_path):
    g = corridor(tmp_path)
    worlds = Belief.initial(g).worlds
    fails = failure_points(short_way(g), worlds)
    assert sorted(fails, key=lambda f: -1 if f is None else f) == [None, 3]  # open: works; blocked: 3 moves lost
    assert dict(zip([BLOCKED in w for w in worlds], fails)) == {False: None, True: 3}


def test_a_sign_that_tells_the_failure_is_read_and_one_that_cannot_is_not(tmp_path):
    g = corridor(tmp_path)
    sign = g.by_name["(read-sign s)"]
    worlds = Belief.initial(g).worlds
    best = worth_sensing(short_way(g), worlds, [sign], cost=1.0)
    assert best is not None and best[0] is sign and best[1] == pytest.approx(1.5)  # half the worlds save 3
    assert worth_sensing(short_way(g), worlds, [sign], cost=2.0) is None  # not worth two actions
    # a sign that says nothing about the door (no clause ties them) is never worth reading
    loose = corridor(tmp_path, clauses="")
    assert worth_sensing(short_way(loose), Belief.initial(loose).worlds, [loose.by_name["(read-sign s)"]], 0.5) is None


@pytest.mark.parametrize("blocked", [True, False])
def test_the_agent_reads_the_sign_before_walking_to_the_door(tmp_path, blocked):
    g = corridor(tmp_path)
    world = frozenset({BLOCKED, CLUE}) if blocked else frozenset()
    plain = ContingentAgent(g, FastDownward(), AgentConfig(sense_on_the_way=False)).run(ContingentSimulator(g, world))
    ahead = ContingentAgent(g, FastDownward()).run(ContingentSimulator(g, world))  # the default senses on the way
    for ep in (plain, ahead):
        assert ep.solved and verify_run(g, world, ep.steps).ok, ep.reason
    assert ahead.steps[0].action == "(read-sign s)" and ahead.steps[0].expected is None
    if blocked:  # the long way at once: 1 reading + 8 moves, not 3 moves there, 3 back and 8
        assert (ahead.executed, plain.executed) == (9, 15)
    else:  # the door is known open from the sign: no look at it
        assert ahead.executed == plain.executed == 5
        assert not any(s.action.startswith("(try-door") for s in ahead.steps)


# -- tests chosen by information (most_informative) ------------------------------------------

# A secret among N points in a row, in LW1's dialect; a test tells whether it lies below a point,
# one guess must name it. A binary search needs ceil(log2 N) tests.
ROW = """(define (domain row)
  (:types point)
  (:predicates (secret ?p - point) (before ?p ?q - point) (below) (may-guess) (found) (lamp) (sign ?p - point))
  (:variable where (forall (?p - point) (secret ?p)))
  (:obs-variable answer (below))
  (:action test :parameters (?p - point)
    :sensing (model-for answer (below) (exists (?q - point) (and (secret ?q) (before ?q ?p))))
             (model-for answer (not (below)) (or (secret ?p) (exists (?q - point) (and (secret ?q) (before ?p ?q))))))
  (:action look-lamp :observe (lamp))
  (:action guess :parameters (?p - point) :precondition (may-guess)
    :effect (and (not (may-guess)) (when (secret ?p) (found)))))
"""


def row(tmp_path, n: int, secrets=()):
    points = " ".join(f"p{i}" for i in range(n))
    order = " ".join(f"(before p{i} p{j})" for i in range(n) for j in range(i + 1, n))
    problem = (f"(define (problem row-{n}) (:domain row) (:objects {points} - point)\n"
               f"  (:init (may-guess) (unknown (lamp)) {order}) (:goal (found)))")
    hidden = "".join(f"(:hidden (secret p{i}))" for i in secrets)
    files = [write(tmp_path, "d.pddl", ROW), write(tmp_path, "p.pddl", problem)]
    if hidden:
        files.append(write(tmp_path, "h.pddl", f"(define (problem row-{n}) {hidden})"))
    task, _ = load_task(*files)
    return task


def row_tests(g):
    return {a.args[0]: a for a in g.actions if a.observe is not None and a.schema == g.by_name["(test p1)"].schema}


def test_the_middle_test_is_chosen_over_the_one_the_plan_hopes_for(tmp_path):
    g = ground(row(tmp_path, 8))
    worlds = Belief.initial(g).worlds
    tests = row_tests(g)
    lamp = next(a for a in g.actions if a.observe == Atom("lamp", ()))
    best = most_informative(tests["p1"], worlds, [*tests.values(), lamp])
    assert best is not None and best[0] is tests["p4"] and best[1] == pytest.approx(1.0)  # 4 points below, 4 not
    # the lamp splits the worlds evenly too, but says nothing about the secret: never chosen
    assert most_informative(tests["p1"], worlds, [lamp]) is None
    assert most_informative(tests["p1"], worlds, [lamp], same_schema=False) is None
    # the planned test is kept where no other splits the worlds more evenly
    assert most_informative(tests["p4"], worlds, list(tests.values())) is None


def test_a_test_that_settles_nothing_the_plan_asks_is_not_chosen(tmp_path):
    g = ground(row(tmp_path, 8))
    tests = row_tests(g)
    # the secret lies in p4..p7: testing p2 (below p2?) is known false, and p1 alike
    worlds = [w for w in Belief.initial(g).worlds if not any(Atom("secret", (f"p{i}",)) in w for i in range(4))]
    assert most_informative(tests["p5"], worlds, [tests["p2"]]) is None  # its outcome is known there
    best = most_informative(tests["p5"], worlds, list(tests.values()))
    assert best is not None and best[0] is tests["p6"]  # p4 p5 below p6, p6 p7 not


@pytest.mark.parametrize("n", [8, 16])
def test_the_agent_searches_the_row_by_halves(tmp_path, n):
    from bklva.evaluation.contingent import run_contingent

    task = row(tmp_path, n, secrets=range(n))
    chosen = run_contingent(task)
    hoped = run_contingent(task, agent=AgentConfig(choose_tests=False))
    assert all(r.solved and r.verified == "ok" for r in chosen + hoped)
    bound = math.ceil(math.log2(n))
    assert max(r.sensing for r in chosen) <= bound
    assert sum(r.sensing for r in chosen) < sum(r.sensing for r in hoped)  # the plan's own tests: one point at a time
