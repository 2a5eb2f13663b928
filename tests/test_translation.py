"""The K-translation and the world-tagged translation: structure, determinism, the map back."""

from __future__ import annotations

import pytest

from bklva.belief.state import Belief
from bklva.compile.ktranslate import k_translate
from bklva.compile.tagged import tagged_translate
from bklva.pddl.ground import ground
from bklva.pddl.model import Atom
from bklva.pddl.reader import load_task
from bklva.pddl.writer import write_pddl
from bklva.planners.sas import write_sas
from conftest import clg_instances, instance_id, needs_clg


def _fetch(fetch_paths):
    task, _ = load_task(*fetch_paths)
    g = ground(task)
    return g, Belief.initial(g)


def _names(ct, lits):
    return {(ct.fluents[f], v) for f, v in lits}


def test_sensing_splits_into_two_outcomes_that_need_the_atom_unknown(fetch_paths):
    g, b = _fetch(fetch_paths)
    ct = k_translate(g, b.known_true, b.known_false)
    outcomes = [a for a in ct.actions if a.origin.kind == "sense" and a.origin.action.name == "(look cup kitchen)"]
    assert sorted(a.origin.value for a in outcomes) == [False, True]
    for a in outcomes:
        pre = _names(ct, a.precondition)
        assert ("kt_in_cup_kitchen", False) in pre and ("kf_in_cup_kitchen", False) in pre
        assert ("kt_at_kitchen", True) in pre and ("kt_light-on_kitchen", True) in pre
        (eff,) = a.effects
        assert ct.fluents[eff.fluent] == ("kt_in_cup_kitchen" if a.origin.value else "kf_in_cup_kitchen")


def test_effects_add_knowledge_and_delete_the_opposite(fetch_paths):
    g, b = _fetch(fetch_paths)
    ct = k_translate(g, b.known_true, b.known_false)
    (move,) = [a for a in ct.actions if a.origin.kind == "act" and a.origin.action.name == "(move hall kitchen)"]
    effs = {(ct.fluents[e.fluent], e.value) for e in move.effects if not e.condition}
    assert effs == {("kf_at_hall", True), ("kt_at_hall", False), ("kt_at_kitchen", True), ("kf_at_kitchen", False)}


def test_conditional_effects_get_support_and_cancellation():
    from bklva.pddl.reader import parse_domain, parse_problem
    from bklva.pddl.model import ContingentTask

    dom = parse_domain("""(define (domain c) (:predicates (a) (b) (on))
      (:action flip :effect (when (a) (b))))""")
    prob, _ = parse_problem("(define (problem c1) (:domain c) (:init (unknown (a))) (:goal (b)))", dom)
    g = ground(ContingentTask(dom, prob, {}))
    ct = k_translate(g, [], [Atom("b")])
    (flip,) = [a for a in ct.actions if a.origin.kind == "act"]
    effs = {(tuple(sorted(_names(ct, e.condition))), ct.fluents[e.fluent], e.value) for e in flip.effects}
    assert (( ("kt_a", True),), "kt_b", True) in effs  # support: K a -> K b
    assert ((("kt_a", True),), "kf_b", False) in effs
    assert ((("kf_a", False),), "kf_b", False) in effs  # cancellation: a not known false -> forget K not-b


def test_inference_only_from_clauses_over_unchanging_atoms(fetch_paths):
    g, b = _fetch(fetch_paths)
    # (in cup ?r) changes when the cup is picked, so the oneof says nothing about later states.
    assert g.invariant_clauses == ()
    ct = k_translate(g, b.known_true, b.known_false)
    assert not [a for a in ct.actions if a.origin.kind == "infer"]


@needs_clg
def test_oneof_inference_actions_on_doors():
    inst = next(p for p in clg_instances() if p.name == "doors5")
    task, _ = load_task(inst / "d.pddl", inst / "p.pddl")
    g = ground(task)
    b = Belief.initial(g)
    ct = k_translate(g, b.known_true, b.known_false)
    infer = [a for a in ct.actions if a.origin.kind == "infer"]
    # 2 oneof clauses of 5 doors: 5 "last one open" + 5 "others closed" each.
    assert len(infer) == 20 and all(a.cost == 0 and not a.origin.executes for a in infer)


def test_every_compiled_action_maps_back(fetch_paths):
    g, b = _fetch(fetch_paths)
    for ct in (k_translate(g, b.known_true, b.known_false), tagged_translate(g, b.worlds)):
        names = [a.name for a in ct.actions]
        assert len(names) == len(set(names))
        for a in ct.actions:
            assert a.origin.kind in ("act", "sense", "infer")
            if a.origin.kind != "infer":
                assert a.origin.action.name in g.by_name


@pytest.mark.parametrize("kind", ["k", "tagged"])
def test_compiling_twice_gives_identical_text(fetch_paths, kind):
    texts = []
    for _ in range(2):
        g, b = _fetch(fetch_paths)
        ct = k_translate(g, b.known_true, b.known_false) if kind == "k" else tagged_translate(g, b.worlds)
        texts.append((write_pddl(ct), write_sas(ct)))
    assert texts[0] == texts[1]


@needs_clg
@pytest.mark.parametrize("inst", clg_instances(), ids=instance_id)
def test_clg_translation_is_deterministic(inst):
    out = []
    for _ in range(2):
        task, _ = load_task(inst / "d.pddl", inst / "p.pddl")
        g = ground(task)
        b = Belief.initial(g)
        out.append(write_pddl(k_translate(g, b.known_true, b.known_false)))
    assert out[0] == out[1]


def test_tagged_knowledge_is_derived_over_worlds(fetch_paths):
    g, b = _fetch(fetch_paths)
    ct = tagged_translate(g, b.worlds)
    heads = {ct.fluents[r.head] for r in ct.axioms}
    assert "kt_in_cup_kitchen" in heads and all(ct.fluents[f] for f in ct.derived)
    (look_true,) = [a for a in ct.actions if a.origin.kind == "sense" and a.origin.value
                    and a.origin.action.name == "(look cup kitchen)"]
    # Seeing the cup in the kitchen rules out every world where it is elsewhere.
    assert len(look_true.effects) == len(b.worlds)
    assert {ct.fluents[e.fluent].split("_")[0] for e in look_true.effects} == {"out"}
