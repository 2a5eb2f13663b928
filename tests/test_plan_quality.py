"""Plan quality: inference through clauses over changed atoms while they hold; costs of assumed outcomes."""

from __future__ import annotations

import pytest

from bklva.agent.contingent import COST_SCALE, AgentConfig, ContingentAgent
from bklva.belief.state import Belief
from bklva.compile.incremental import Translator
from bklva.compile.ktranslate import changing_clauses, k_translate
from bklva.pddl.ground import ground
from bklva.pddl.model import Atom
from bklva.pddl.reader import load_task
from bklva.planners.fast_downward import FastDownward
from conftest import needs_clg, write

# The item is in exactly one room; taking it changes where it is, so the oneof is a clause over
# changed atoms: true at the start, broken once the item is taken.
DOMAIN = """(define (domain find)
  (:types room)
  (:predicates (at ?r - room) (in ?r - room) (holding))
  (:action go :parameters (?a - room ?b - room) :precondition (at ?a) :effect (and (not (at ?a)) (at ?b)))
  (:action look :parameters (?r - room) :precondition (at ?r) :observe (in ?r))
  (:action take :parameters (?r - room) :precondition (and (at ?r) (in ?r))
     :effect (and (holding) (not (in ?r)))))
"""
PROBLEM = """(define (problem find3) (:domain find)
  (:objects hall r1 r2 r3 - room)
  (:init (at hall) (unknown (in r1)) (unknown (in r2)) (unknown (in r3)) (oneof (in r1) (in r2) (in r3)))
  (:goal (holding)))
"""


@pytest.fixture
def find(tmp_path):
    task, _ = load_task(write(tmp_path, "d.pddl", DOMAIN), write(tmp_path, "p.pddl", PROBLEM))
    return ground(task)


def _in(r: str) -> Atom:
    return Atom("in", (r,))


def _plan_origins(ct):
    result = FastDownward().plan(ct)
    assert result.solved, result.status
    return [ct.action_named(n).origin for n in result.plan]


def test_the_clause_over_changed_atoms_is_tracked_not_invariant(find):
    (clause,) = changing_clauses(find)
    assert clause.kind == "oneof" and not find.invariant_clauses


def test_a_holding_clause_lets_the_plan_infer_instead_of_sensing(find):
    # r1 and r2 seen empty: the item must be in r3, but only the clause says so
    known_true = frozenset({Atom("at", ("hall",))})
    known_false = frozenset(find.fluents) - known_true - {_in("r3")}
    with_clause = k_translate(find, known_true, known_false, holding=changing_clauses(find))
    without = k_translate(find, known_true, known_false)
    assert not any(o.kind == "sense" for o in _plan_origins(with_clause))
    assert any(o.kind == "sense" for o in _plan_origins(without))
    # named nowhere as holding, the clause's fluent starts false and nothing is inferred
    not_holding = k_translate(find, known_true, known_false, holding=())
    assert any(o.kind == "sense" for o in _plan_origins(not_holding))


def test_an_action_changing_a_clause_atom_breaks_the_clause(find):
    ct = k_translate(find, set(), set(), holding=changing_clauses(find))
    holds = [i for i, name in enumerate(ct.fluents) if name.startswith("holds")]
    assert len(holds) == 1
    take = next(a for a in ct.actions if a.origin.kind == "act" and a.origin.action.name == "(take r1)")
    go = next(a for a in ct.actions if a.origin.kind == "act" and a.origin.action.name == "(go hall r1)")
    assert any(e.fluent == holds[0] and not e.value and not e.condition for e in take.effects)
    assert all(e.fluent != holds[0] for e in go.effects)
    infer = [a for a in ct.actions if a.origin.kind == "infer"]
    assert infer and all((holds[0], True) in a.precondition for a in infer)


def test_the_belief_says_which_clauses_still_hold(find):
    b = Belief.initial(find)
    clauses = changing_clauses(find)
    assert b.holding(clauses) == clauses
    b = b.progress(find.by_name["(go hall r1)"]).observe(_in("r1"), True)
    assert b.holding(clauses) == clauses
    b = b.progress(find.by_name["(take r1)"])
    assert b.holding(clauses) == ()  # the item is in no room now


def test_reuse_across_holding_sets_gives_the_fresh_initial_state(find):
    tr = Translator(exact=True)
    clauses = changing_clauses(find)
    kt, kf = frozenset({Atom("at", ("hall",))}), frozenset()
    tr.k(find, kt, kf, clauses)
    reused = tr.k(find, kt, kf, ())
    fresh = k_translate(find, kt, kf, holding=())
    assert {reused.fluents[i] for i in reused.init} == {fresh.fluents[i] for i in fresh.init}
    assert tr.stats.k_translations == 1


def test_likelier_outcomes_cost_less_to_assume(find):
    agent = ContingentAgent(find, FastDownward(), AgentConfig(assumption_weight=4.0, sensing_cost=2.0))
    belief = Belief.initial(find)
    plain = k_translate(find, belief.known_true, belief.known_false)
    costed = agent._costed(plain, belief)
    look = {a.origin.value: a.cost for a in costed.actions
            if a.origin.kind == "sense" and a.origin.action.name == "(look r1)"}
    # the item is in r1 in one world of three: assuming it is there is the surprise
    assert look[True] > look[False] > 2 * COST_SCALE
    assert all(a.cost == COST_SCALE for a in costed.actions if a.origin.kind == "act")
    unit = ContingentAgent(find, FastDownward(), AgentConfig(assumption_weight=0.0))
    assert unit._costed(plain, belief) is plain and unit.cost_planner is None


@pytest.mark.parametrize("bad", [{"sensing_cost": -1.0}, {"assumption_weight": float("nan")}])
def test_costs_must_be_finite_and_not_negative(bad):
    with pytest.raises(ValueError):
        AgentConfig(**bad)


@pytest.mark.parametrize("weight", [0.0, 4.0])
def test_the_agent_finds_the_item_in_every_world(find, weight):
    from bklva.envs.contingent import ContingentSimulator
    from bklva.evaluation.verify import verify_run

    agent = ContingentAgent(find, FastDownward(), AgentConfig(assumption_weight=weight))
    for room in ("r1", "r2", "r3"):
        ep = agent.run(ContingentSimulator(find, frozenset({_in(room)})))
        assert ep.solved, ep.reason
        assert verify_run(find, frozenset({_in(room)}), ep.steps).ok
        assert ep.sensing_steps <= 2  # the third room is inferred, never looked into


def _task_and_plan():
    from bklva.compile.classical import CAction, CEffect, ClassicalTask, Origin, Rule

    # fluents: 0 here, 1 there, 2 light, 3 seen, 4 derived "there or light"
    act = Origin("act")
    move = CAction("move", ((0, True),), (CEffect((), 1, True), CEffect((), 0, False)), 1, act)
    look_light = CAction("look-light", ((2, True),), (CEffect((), 3, True),), 1, Origin("sense", value=True))
    look_there = CAction("look-there", ((1, True),), (CEffect((), 3, True),), 1, Origin("sense", value=True))
    look_either = CAction("look-either", ((4, True),), (CEffect((), 3, True),), 1, Origin("sense", value=False))
    task = ClassicalTask("t", ("here", "there", "light", "seen", "either"), frozenset({4}), frozenset({0, 2}), (),
                         (move, look_light, look_there, look_either), (Rule(4, ((1, True),)), Rule(4, ((2, True),))))
    return task, move, look_light, look_there, look_either


def test_sensing_moves_before_actions_it_does_not_depend_on():
    from bklva.agent.contingent import sense_early

    task, move, look_light, look_there, look_either = _task_and_plan()
    assert sense_early(task, [move, look_light]) == [look_light, move]
    assert sense_early(task, [move, look_there]) == [move, look_there]  # it needs where the move goes
    # read through a derived fluent whose rules read what the move changes: it stays
    assert sense_early(task, [move, look_either]) == [move, look_either]
    # sensing keeps its order among itself
    assert sense_early(task, [move, look_there, look_light]) == [move, look_there, look_light]


def test_the_weighted_a_star_search_plans(find):
    from bklva.agent.contingent import WASTAR_SEARCH
    from bklva.planners.fast_downward import FastDownwardConfig

    b = Belief.initial(find)
    ct = k_translate(find, b.known_true, b.known_false)
    result = FastDownward(FastDownwardConfig(alias=None, search=WASTAR_SEARCH)).plan(ct)
    assert result.solved, result.status
    assert ct.action_named(result.plan[-1]).origin.action.schema == "take"


def test_the_default_search_is_chosen_by_the_size_of_the_task(find):
    from dataclasses import replace

    from bklva.agent.contingent import FEW_WORLDS, LARGE_TASK, WASTAR_SEARCH, default_planner, search_for
    from bklva.planners.fast_downward import FastDownwardConfig

    assert len(find.actions) <= LARGE_TASK
    cfg = default_planner(time_limit=7.0)
    assert search_for(find, cfg) is cfg  # small: the weighted A*
    big = replace(find, actions=find.actions * (LARGE_TASK // len(find.actions) + 1))
    chosen = search_for(big, cfg)
    assert (chosen.alias, chosen.search, chosen.time_limit) == ("lama-first", None, 7.0)  # the limits stay
    lama = FastDownwardConfig(alias="lama-first")
    assert search_for(big, lama) is lama  # a search the caller chose is kept
    # a large task whose belief starts with few worlds keeps the weighted A*
    assert search_for(big, cfg, worlds=FEW_WORLDS) is cfg
    assert search_for(big, cfg, worlds=FEW_WORLDS + 1).alias == "lama-first"
    worlds = Belief.initial(find).world_count
    agent = ContingentAgent(big, FastDownward(cfg))
    assert agent.planner.config.alias == ("lama-first" if worlds > FEW_WORLDS else None)
    kept = ContingentAgent(big, FastDownward(cfg), AgentConfig(search_by_size=False))
    assert kept.planner.config.search == WASTAR_SEARCH


def test_a_belief_of_few_worlds_is_planned_by_the_a_star(find):
    from bklva.agent.contingent import ASTAR_SEARCH, NEAR_CERTAIN, default_planner, search_near_certain
    from bklva.planners.fast_downward import FastDownwardConfig

    cfg = default_planner(time_limit=7.0)
    near = search_near_certain(cfg)
    assert (near.search, near.time_limit) == (ASTAR_SEARCH, 7.0)  # the limits stay
    assert search_near_certain(FastDownwardConfig(alias="lama-first")) is None  # a search the caller chose is kept
    agent = ContingentAgent(find, FastDownward(cfg))
    b = Belief.initial(find)
    assert b.world_count > NEAR_CERTAIN
    assert agent._planner_for(b) is agent.planner
    narrowed = b
    while narrowed.world_count > NEAR_CERTAIN:  # observe atoms of one world until few are left
        atom = next(a for a in sorted(b.worlds[0], key=str) if narrowed.value(a) is None)
        narrowed = narrowed.observe(atom, True)
    assert agent._planner_for(narrowed) is agent.near_planner
    assert agent.near_planner.config.search == ASTAR_SEARCH
    off = ContingentAgent(find, FastDownward(cfg), AgentConfig(near_certain=False))
    assert off.near_planner is None and off._planner_for(narrowed) is off.planner
    result = agent.near_planner.plan(k_translate(find, narrowed.known_true, narrowed.known_false))
    assert result.solved, result.status


@needs_clg
def test_plan_quality_script_writes_the_page_with_its_targets(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).parent.parent / "benchmarks" / "plan_quality.py"
    out, js = tmp_path / "pq.md", tmp_path / "pq.json"
    proc = subprocess.run([sys.executable, str(script), "--only", "unix1", "--runs", "2", "--no-variants",
                           "--weights", "", "--out", str(out), "--json", str(js)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(js.read_text())
    assert list(doc["meta"]["configs"]) == ["before", "sense early", "after"]
    (unix1,) = doc["results"]
    for runs in unix1["variants"].values():
        assert [r["solved"] for r in runs] == [True, True]
        assert all(r["physical"] + r["sensing"] == r["actions"] for r in runs)
    page = out.read_text()
    assert "## Targets (issue 17)" in page and "unix/unix1" in page
    # the page again from the recorded runs, unchanged in its tables
    again = tmp_path / "again.md"
    proc = subprocess.run([sys.executable, str(script), "--page-from", str(js), "--out", str(again)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert page.split("## Configurations")[1] == again.read_text().split("## Configurations")[1]
