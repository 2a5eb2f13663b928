"""The K-translation and the world-tagged translation: structure, determinism, the map back."""

from __future__ import annotations

import pytest

from bklva.belief.state import Belief
from bklva.compile.ktranslate import k_translate
from bklva.compile.tagged import tagged_translate
from bklva.compile.writer import write_pddl
from bklva.pddl.ground import ground
from bklva.pddl.model import Atom
from bklva.pddl.reader import load_task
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


# -- incremental translation and the SAS+ template -------------------------------------

from bklva.compile.classical import CAction, CEffect, ClassicalTask, Origin  # noqa: E402
from bklva.compile.incremental import Translator  # noqa: E402
from bklva.planners.fast_downward import FastDownward, FastDownwardConfig  # noqa: E402
from bklva.planners.sas import relevant_fluents, sas_template  # noqa: E402


def _knowledge_states(g, b, limit=6):
    """The belief after sensing, one by one, the atoms the sensing actions observe (values from one world)."""
    world = b.worlds[0]
    states = [b]
    for a in g.actions:
        if a.observe is not None and a.observe not in b.known_true | b.known_false:
            b = b.observe(a.observe, a.observe in world)
            states.append(b)
            if len(states) > limit:
                break
    return states


def _optimal_cost(ct):
    r = FastDownward(FastDownwardConfig(alias=None, search="astar(blind())", time_limit=60)).plan(ct)
    return r.status, r.cost


def test_exact_reuse_gives_the_fresh_translation(fetch_paths):
    g, b = _fetch(fetch_paths)
    tr = Translator(exact=True)
    for s in _knowledge_states(g, b) + [b]:
        fresh = k_translate(g, s.known_true, s.known_false)
        got = tr.k(g, s.known_true, s.known_false)
        assert (write_pddl(got), write_sas(got)) == (write_pddl(fresh), write_sas(fresh))
    assert tr.stats.k_calls > tr.stats.k_translations  # the initial belief again: reused


def _doors5():
    from conftest import CLG

    task, _ = load_task(CLG / "doors" / "doors5" / "d.pddl", CLG / "doors" / "doors5" / "p.pddl")
    g = ground(task)
    return g, Belief.initial(g)


@needs_clg
def test_growing_reuse_plans_the_same_knowledge():
    g, b = _doors5()  # sensing tells where the doors are: atoms no action changes
    tr = Translator()
    states = _knowledge_states(g, b, limit=4)
    first, last = (k_translate(g, s.known_true, s.known_false) for s in (states[0], states[-1]))
    assert len(last.fluents) < len(first.fluents)  # a fresh translation would fold more each time
    for s in states:
        got = tr.k(g, s.known_true, s.known_false)
        assert _optimal_cost(got) == _optimal_cost(k_translate(g, s.known_true, s.known_false))
    assert tr.stats.k_translations == 1  # knowledge only grew: one translation served every state
    assert tr.stats.k_calls == len(states)


@needs_clg
def test_a_folded_atom_that_is_no_longer_known_forces_a_fresh_translation():
    g, b = _doors5()
    states = _knowledge_states(g, b, limit=2)
    tr = Translator()
    last = states[-1]
    tr.k(g, last.known_true, last.known_false)
    # back to the initial knowledge: atoms folded above are unknown again
    got = tr.k(g, b.known_true, b.known_false)
    assert tr.stats.k_translations == 2
    assert write_sas(got) == write_sas(k_translate(g, b.known_true, b.known_false))


def test_incremental_off_translates_every_time(fetch_paths):
    g, b = _fetch(fetch_paths)
    tr = Translator(incremental=False)
    for _ in range(3):
        tr.k(g, b.known_true, b.known_false)
    assert tr.stats.k_translations == 3


def test_tagged_reuse_rules_out_the_spare_tags(fetch_paths):
    g, b = _fetch(fetch_paths)
    tr = Translator()
    worlds = b.worlds
    first = tr.tagged(g, worlds)
    fewer = worlds[: max(len(worlds) // 2, 1) + (len(worlds) % 2)]  # at least half of them
    got = tr.tagged(g, fewer)
    assert tr.stats.tagged_translations == 1 and got.fluents == first.fluents
    assert _optimal_cost(got) == _optimal_cost(tagged_translate(g, fewer))
    exact = Translator(exact=True)
    exact.tagged(g, worlds)
    again = exact.tagged(g, worlds)
    assert exact.stats.tagged_translations == 1 and write_sas(again) == write_sas(tagged_translate(g, worlds))
    exact.tagged(g, fewer)
    assert exact.stats.tagged_translations == 2


def test_sas_template_rewrites_only_the_initial_state(fetch_paths):
    g, b = _fetch(fetch_paths)
    ct = k_translate(g, b.known_true, b.known_false)
    template = sas_template(ct)  # built when the planner first writes the task
    other = ct.with_init(set(list(ct.init)[:1]))
    assert sas_template(other) is template  # carried over, not rebuilt
    fresh = ClassicalTask(ct.name, ct.fluents, ct.derived, other.init, ct.goal, ct.actions, ct.axioms)
    assert write_sas(other) == write_sas(fresh)


def test_relevance_leaves_out_what_the_goal_never_reads():
    # f0 -> f1 is the way to the goal f1; f2 is only written (by both actions), f3 only by 'noise'.
    acts = (
        CAction("go", ((0, True),), (CEffect((), 1, True), CEffect((), 2, True)), 1, Origin("infer")),
        CAction("noise", ((2, True),), (CEffect((), 3, True),), 1, Origin("infer")),
    )
    ct = ClassicalTask("t", ("f0", "f1", "f2", "f3"), frozenset(), frozenset({0}), ((1, True),), acts, ())
    assert relevant_fluents(ct) == {0, 1}
    text = write_sas(ct)
    assert "f2" not in text and "f3" not in text and "noise" not in text
    assert "f2" in write_sas(ct, relevant=False)
    for relevant_only in (True, False):
        r = FastDownward(FastDownwardConfig(relevant_only=relevant_only)).plan(ct)
        assert r.solved and r.plan == ("go",)


@pytest.mark.parametrize("kind", ["k", "tagged"])
def test_relevant_part_has_the_same_optimum(fetch_paths, kind):
    g, b = _fetch(fetch_paths)
    ct = k_translate(g, b.known_true, b.known_false) if kind == "k" else tagged_translate(g, b.worlds)
    costs = set()
    for relevant_only in (True, False):
        r = FastDownward(FastDownwardConfig(alias=None, search="astar(blind())", relevant_only=relevant_only)).plan(ct)
        assert r.solved
        costs.add(r.cost)
    assert len(costs) == 1


def test_operator_lines_kept_on_actions_give_the_same_text(fetch_paths):
    from dataclasses import replace

    g, b = _fetch(fetch_paths)
    ct = k_translate(g, b.known_true, b.known_false)
    write_sas(ct)  # writes and keeps every operator's lines
    sub = replace(ct, actions=tuple(a for a in ct.actions if a.origin.kind != "sense" or a.origin.value))
    copies = replace(sub, actions=tuple(replace(a) for a in sub.actions))  # new action objects: nothing kept
    assert write_sas(sub) == write_sas(copies)
    assert write_sas(sub, relevant=False) == write_sas(copies, relevant=False)


# -- the compact form of the clauses' inferences (bklva.compile.inference) --------------------

from hypothesis import given, settings, strategies as st  # noqa: E402

from bklva.compile.ktranslate import COMPACT_ABOVE, k_translate_indexed  # noqa: E402
from bklva.pddl.ground import GroundAction, GroundEffect, GroundTask  # noqa: E402
from bklva.pddl.model import TRUE, Clause, Literal  # noqa: E402
from fuzz import no_hang  # noqa: E402


def _clause_task(clauses, changing=()):
    """A ground task over atoms a0 ... whose initial clauses are ``clauses``; one action changes ``changing``."""
    atoms = tuple(sorted({l.atom for c in clauses for l in c.literals}, key=str))
    actions = ()
    if changing:
        actions = (GroundAction("flip", (), TRUE, tuple(GroundEffect((), Literal(a, True)) for a in changing), None),)
    return GroundTask(None, actions, atoms, frozenset(), atoms, tuple(clauses), TRUE)


def _inferable(ct, state):
    """The K-fluents one inference step can add in ``state`` (basic fluents true), derived fluents evaluated."""
    true = set(state)
    changed = True
    while changed:
        changed = False
        for r in ct.axioms:
            if r.head not in true and all((f in true) == v for f, v in r.body):
                true.add(r.head)
                changed = True
    return {e.fluent for a in ct.actions if a.origin.kind == "infer"
            and all((f in true) == v for f, v in a.precondition)
            for e in a.effects if not e.condition and e.value and e.fluent not in state}


_ATOMS = [Atom("a", (str(i),)) for i in range(6)]
_clauses = st.lists(st.tuples(st.sampled_from(["or", "oneof"]),
                              st.lists(st.tuples(st.sampled_from(_ATOMS), st.booleans()), min_size=1, max_size=5,
                                       unique_by=lambda t: t[0])),
                    min_size=1, max_size=6)


@settings(max_examples=60, deadline=None)
@given(spec=_clauses, seed=st.integers(0, 2 ** 16), holding=st.booleans())
def test_compact_inferences_infer_what_the_direct_ones_do(spec, seed, holding):
    """In every knowledge state, one step of the compact form adds exactly the K-fluents one step of
    the direct form adds (the direct oneof's "every other one false" adds several at once)."""
    import random

    clauses = [Clause(kind, tuple(Literal(a, v) for a, v in lits)) for kind, lits in spec]
    changing = (clauses[0].literals[0].atom,) if holding else ()
    g = _clause_task(clauses, changing)
    hold = None if not holding else [c for c in clauses if c.literals[0].atom in changing or
                                     any(l.atom in changing for l in c.literals)]
    rng = random.Random(seed)
    with no_hang():
        direct, d_index, _ = k_translate_indexed(g, (), (), holding=hold, compact=False)
        compact, c_index, _ = k_translate_indexed(g, (), (), holding=hold, compact=True)
        assert d_index.keys() == c_index.keys()
        d_key = {i: k for k, i in d_index.items()}
        for _ in range(20):
            keys = [k for k in d_index if rng.random() < 0.4]
            d_new = {d_key[f] for f in _inferable(direct, {d_index[k] for k in keys})}
            c_key = {i: k for k, i in c_index.items()}
            c_new = {c_key[f] for f in _inferable(compact, {c_index[k] for k in keys})}
            assert c_new == d_new, (clauses, keys)


def _row(n):
    """LW1's binary search over ``n`` points, as its clauses read after grounding: test p answers yes
    exactly when the secret is one of the points below p, and the secret is one of the points."""
    s = [Atom("secret", (f"p{i}",)) for i in range(n)]
    t = [Atom("below", (f"p{p}",)) for p in range(n)]
    clauses = [Clause("oneof", tuple(Literal(a) for a in s))]
    for p in range(1, n):
        clauses.append(Clause("or", (Literal(t[p], False), *(Literal(s[q]) for q in range(p)))))
        clauses += [Clause("or", (Literal(t[p]), Literal(s[q], False))) for q in range(p)]
    return _clause_task(clauses)


def test_compact_inferences_grow_with_the_square_of_the_row():
    sizes = {}
    for n in (16, 32, 64):
        ct = k_translate_indexed(_row(n), (), (), compact=True)[0]
        sizes[n] = sum(len(a.precondition) for a in ct.actions) + sum(len(r.body) for r in ct.axioms)
        assert len([a for a in ct.actions if a.origin.kind == "infer"]) <= 4 * n  # one per literal
    assert sizes[64] / sizes[32] < 4.5 and sizes[32] / sizes[16] < 4.5  # the direct form: about 8
    # the default chooses by size: the row over 64 points is past the threshold, a small one is not
    assert sum(a.origin.kind == "infer" for a in k_translate_indexed(_row(64), (), ())[0].actions) <= 4 * 64
    small = k_translate_indexed(_row(4), (), ())[0]
    assert all(a.name.endswith(("last", "excl")) for a in small.actions if a.origin.kind == "infer")
    assert COMPACT_ABOVE > 2_400  # the bundled CLG instances (at most about 2,300) keep the direct form


def test_compact_inferences_on_the_row_learn_the_secret_from_two_answers():
    g = _row(8)
    ct, index, _ = k_translate_indexed(g, (), (), compact=True)
    below = {Atom("below", ("p5",)): True, Atom("below", ("p4",)): False}
    state = {index[(a, v)] for a, v in below.items()}
    for _ in range(40):  # inference steps until nothing new
        new = _inferable(ct, state)
        if not new:
            break
        state |= new
    known = {k for k, i in index.items() if i in state}
    assert (Atom("secret", ("p4",)), True) in known
    assert all((Atom("secret", (f"p{i}",)), False) in known for i in range(8) if i != 4)


@needs_clg
@pytest.mark.parametrize("inst", clg_instances(), ids=instance_id)
def test_clg_instances_keep_the_direct_inferences(inst):
    """Every bundled CLG instance stays under COMPACT_ABOVE: its tasks are written as before."""
    task, _ = load_task(inst / "d.pddl", inst / "p.pddl")
    g = ground(task)
    b = Belief.initial(g)
    for holding in (None, g.clauses):
        ct = k_translate(g, b.known_true, b.known_false, holding=holding)
        assert all(a.name.endswith(("last", "excl")) for a in ct.actions if a.origin.kind == "infer")
        assert not [r for r in ct.axioms if ct.fluents[r.head].startswith(("can_", "and_", "any_"))]
