"""The factored belief (bklva.belief.factored) knows exactly what the enumerated belief knows."""

from __future__ import annotations

import numpy as np
import pytest

from bklva.belief.factored import Factor, FactoredBelief, components
from bklva.belief.state import Belief, LiteralBelief, initial_belief
from bklva.envs.contingent import ContingentSimulator
from bklva.pddl.ground import applicable, apply, ground
from bklva.pddl.reader import load_task
from conftest import clg_instances, hidden_file, instance_id, needs_clg, write

# A truck and a box, each at one of two places, and a lamp: three independent parts. Grabbing
# where the truck is loads the box only if it is there too, which ties the truck's part, the
# box's part and 'loaded' (known false at the start) together.
DOMAIN = """(define (domain carry)
  (:types place)
  (:predicates (truck ?l - place) (box ?l - place) (loaded) (lamp) (road ?a ?b - place))
  (:action drive :parameters (?a ?b - place) :precondition (road ?a ?b)
     :effect (when (truck ?a) (and (not (truck ?a)) (truck ?b))))
  (:action grab :parameters (?l - place)
     :effect (when (and (truck ?l) (box ?l)) (and (loaded) (not (box ?l)))))
  (:action look-truck :parameters (?l - place) :observe (truck ?l))
  (:action look-box :parameters (?l - place) :observe (box ?l))
  (:action feel-load :observe (loaded))
  (:action see-lamp :observe (lamp))
  (:action switch :effect (when (lamp) (not (lamp)))))
"""
PROBLEM = """(define (problem carry-1) (:domain carry)
  (:objects l1 l2 - place)
  (:init (road l1 l2) (road l2 l1)
    (unknown (truck l1)) (unknown (truck l2)) (oneof (truck l1) (truck l2))
    (unknown (box l1)) (unknown (box l2)) (oneof (box l1) (box l2))
    (unknown (lamp)))
  (:goal (loaded)))
"""


@pytest.fixture
def carry(tmp_path):
    task, _ = load_task(write(tmp_path, "d.pddl", DOMAIN), write(tmp_path, "p.pddl", PROBLEM))
    return ground(task)


def random_walk(g, exact, other, rng, steps: int):
    """Random actions (sensing answered by a hidden world drawn from the exact belief); yields both beliefs."""
    world = exact.worlds[rng.integers(len(exact.worlds))]
    sim_state = world
    for _ in range(steps):
        options = [a for a in g.actions if exact.knows(a.precondition)]
        a = options[rng.integers(len(options))]
        assert applicable(a, sim_state)
        if a.observe is not None:
            if exact.value(a.observe) is not None:
                continue
            v = a.observe in sim_state
            exact, other = exact.observe(a.observe, v), other.observe(a.observe, v)
        else:
            sim_state = apply(a, sim_state)
            exact, other = exact.progress(a), other.progress(a)
        yield a, exact, other


def test_the_parts_are_the_clause_components(carry):
    parts = sorted(sorted(map(str, atoms)) for atoms, _ in components(carry.uncertain, carry.clauses))
    assert parts == [["(box l1)", "(box l2)"], ["(lamp)"], ["(truck l1)", "(truck l2)"]]
    f = FactoredBelief.initial(carry, max_worlds=2)
    assert len(f) == 8 == len(Belief.initial(carry))
    assert initial_belief(carry, max_worlds=2).__class__ is FactoredBelief  # 8 worlds > 2, parts of 2
    assert initial_belief(carry, max_worlds=1).__class__ is LiteralBelief  # a part of 2 > 1


@pytest.mark.parametrize("seed", range(12))
def test_same_knowledge_as_the_enumerated_belief(carry, seed):
    rng = np.random.default_rng(seed)
    exact, factored = Belief.initial(carry), FactoredBelief.initial(carry, max_worlds=8)
    for a, e, f in random_walk(carry, exact, factored, rng, 25):
        assert (f.known_true, f.known_false) == (e.known_true, e.known_false), a.name
        assert isinstance(f, FactoredBelief)
        assert len(f) == len(e)


def test_grabbing_ties_truck_box_and_load_and_then_sensing_the_load_tells_the_box(carry):
    by = carry.by_name
    f = FactoredBelief.initial(carry, max_worlds=8).progress(by["(grab l1)"])
    assert len(f.factors) == 2  # truck, box and loaded merged; the lamp apart
    f = f.observe(carry.by_name["(feel-load)"].observe, True)  # loaded: truck and box were both at l1
    assert {"(loaded)", "(truck l1)"} <= {str(a) for a in f.known_true}
    assert f.value(by["(look-box l1)"].observe) is False  # grabbed: no longer at l1


def test_a_merge_past_the_limit_falls_back_to_sound_known_literals(carry):
    exact, small = Belief.initial(carry), FactoredBelief.initial(carry, max_worlds=2)
    e, s = exact.progress(carry.by_name["(grab l1)"]), small.progress(carry.by_name["(grab l1)"])
    assert isinstance(s, LiteralBelief)  # truck x box (4 worlds) is past 2
    assert s.known_true <= e.known_true and s.known_false <= e.known_false


@needs_clg
@pytest.mark.parametrize("folder", [p for p in clg_instances() if p.parent.name in ("clog", "colorballs", "doors")],
                         ids=instance_id)
def test_clg_instances_with_several_parts(folder):
    task, _ = load_task(folder / "d.pddl", folder / "p.pddl", hidden_file(folder))
    g = ground(task)
    exact = Belief.initial(g)
    biggest = max(len(FactoredBelief.initial(g, 10**6).factors[i].worlds)
                  for i in range(len(FactoredBelief.initial(g, 10**6).factors)))
    factored = FactoredBelief.initial(g, max_worlds=max(biggest, 64))
    assert len(factored) == len(exact)
    rng = np.random.default_rng(0)
    for a, e, f in random_walk(g, exact, factored, rng, 40):
        assert (f.known_true, f.known_false) == (e.known_true, e.known_false), a.name


@needs_clg
def test_belief_tracking_benchmark_writes_its_page(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).parent.parent / "benchmarks" / "belief_tracking.py"
    out, js = tmp_path / "bt.md", tmp_path / "bt.json"
    proc = subprocess.run([sys.executable, str(script), "--only", "clog5", "--runs", "2", "--out", str(out),
                           "--json", str(js)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    (r,) = json.loads(js.read_text())["results"]
    assert r["parts"] == [2, 2, 2] and r["worlds"] == 8
    assert [r["modes"][m]["belief"] for m in ("enumerated", "factored", "literal")] == [
        "Belief", "FactoredBelief", "LiteralBelief"]
    assert all(m["solved"] == 2 for m in r["modes"].values())
    assert "clog/clog5 | 2 x 2 x 2 | 8 |" in out.read_text()


@needs_clg
@pytest.mark.parametrize("folder", clg_instances(), ids=instance_id)
def test_the_factors_are_the_searched_worlds_of_each_part(folder):
    from test_ground_and_worlds import reference_worlds

    task, _ = load_task(folder / "d.pddl", folder / "p.pddl", hidden_file(folder))
    g = ground(task)
    f = FactoredBelief(g.fluents, frozenset(g.facts), tuple(
        Factor(frozenset(atoms), tuple(dict.fromkeys(reference_worlds(atoms, clauses, 10**6))))
        for atoms, clauses in components(g.uncertain, g.clauses)), 10**6, g.invariant_clauses)._shrunk()
    assert FactoredBelief.initial(g, 10**6) == f  # the same parts, the same worlds in the same order


def test_a_generated_doors_world_tracked_part_by_part(tmp_path):
    from test_ground_and_worlds import _generated

    g = ground(_generated(tmp_path, "doors", "--size", "9", "--hidden", "3"))  # 4 walls of 9 places
    f = initial_belief(g, max_worlds=100)
    assert isinstance(f, FactoredBelief) and [len(x.worlds) for x in f.factors] == [9, 9, 9, 9]
    exact = initial_belief(g)
    assert isinstance(exact, Belief) and len(exact) == 9**4 == len(f)
    rng = np.random.default_rng(1)
    for a, e, fb in random_walk(g, exact, f, rng, 30):
        assert (fb.known_true, fb.known_false) == (e.known_true, e.known_false), a.name


def test_a_belief_past_two_to_the_63_worlds_is_counted(tmp_path):
    # 70 lamps, each unknown on its own: 2**70 worlds, a product of 70 parts. Python's len()
    # stops at 2**63 - 1; the belief's world_count (what the planner calls record) does not.
    lamps = " ".join(f"l{i}" for i in range(70))
    domain = """(define (domain lamps) (:types lamp) (:predicates (on ?l - lamp))
      (:action see :parameters (?l - lamp) :observe (on ?l))
      (:action flip :parameters (?l - lamp) :effect (on ?l)))"""
    problem = (f"(define (problem p) (:domain lamps) (:objects {lamps} - lamp) (:init "
               + " ".join(f"(unknown (on l{i}))" for i in range(70)) + ") (:goal (on l0)))")
    task, _ = load_task(write(tmp_path, "d.pddl", domain), write(tmp_path, "p.pddl", problem))
    b = initial_belief(ground(task))
    assert isinstance(b, FactoredBelief)
    assert b.world_count == 2**70
    with pytest.raises(OverflowError):
        len(b)
