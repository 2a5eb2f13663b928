"""bklva as a unified-planning engine: problems built with UP's API, CLG instances through UP, bad input.

Plans are checked here independently of bklva: every initial world the UP problem allows is
enumerated by this file's own code from the problem's oneof/or constraints, and each
world's branch of the ContingentPlan is executed by UP's own SequentialSimulator (action
applicability, effects, observations read from the simulated state, the goal at the leaf).
"""

from __future__ import annotations

import itertools
from collections import OrderedDict

import pytest

up = pytest.importorskip("unified_planning", reason="the UP engine needs the 'up' extra (unified-planning)")

from unified_planning.engines import PlanGenerationResultStatus  # noqa: E402
from unified_planning.model import ContingentProblem, Problem, SensingAction  # noqa: E402
from unified_planning.plans import ActionInstance  # noqa: E402
from unified_planning.shortcuts import (  # noqa: E402
    BoolType, DurativeAction, Fluent, InstantaneousAction, IntType, Object, OneshotPlanner, RealType,
    SequentialSimulator, UserType,
)

import bklva.up  # noqa: E402,F401  (registers the engine)
from bklva.belief.state import LiteralBelief  # noqa: E402
from bklva.compile.ktranslate import k_translate  # noqa: E402
from bklva.errors import BklvaError  # noqa: E402
from bklva.pddl.ground import ground, without_hidden_worlds  # noqa: E402
from bklva.pddl.reader import load_task  # noqa: E402
from bklva.up import UnsupportedUPFeature, UPClosedLoop, from_up, to_up  # noqa: E402

from conftest import clg_instances, instance_id, needs_clg  # noqa: E402

# -- an independent checker ------------------------------------------------------------------


def _hidden_atoms(p):
    return sorted({n.arg(0) if n.is_not() else n for n in p.hidden_fluents}, key=str)


def _lit(node, world):
    return not world[node.arg(0)] if node.is_not() else world[node]


def initial_worlds(p, limit=5000):
    """Every assignment of the hidden fluents that the oneof/or constraints allow (brute force)."""
    hidden = _hidden_atoms(p)
    assert len(hidden) <= 16, "the brute-force world enumeration is for small problems"
    out = []
    for values in itertools.product((False, True), repeat=len(hidden)):
        w = dict(zip(hidden, values))
        if all(sum(_lit(n, w) for n in c) == 1 for c in p.oneof_constraints) and all(
                any(_lit(n, w) for n in c) for c in p.or_constraints):
            out.append(w)
    assert out and len(out) <= limit
    return out


def world_problem(p, world):
    """The classical UP problem of one world: the same fluents, objects, actions and goal."""
    q = Problem(f"{p.name}-world", p.environment)
    for f in p.fluents:
        q.add_fluent(f, default_initial_value=p.fluents_defaults.get(f, False) if f in p.fluents_defaults else False)
    q.add_objects(p.all_objects)
    for a in p.actions:
        if isinstance(a, SensingAction):  # a classical twin: same parameters and preconditions, no effects
            twin = InstantaneousAction(a.name, OrderedDict((x.name, x.type) for x in a.parameters), p.environment)
            for c in a.preconditions:
                twin.add_precondition(c.substitute({x: y for x, y in zip(a.parameters, twin.parameters)}))
            q.add_action(twin)
        else:
            q.add_action(a)
    for node, value in p.explicit_initial_values.items():
        q.set_initial_value(node, value)
    for node, value in world.items():
        q.set_initial_value(node, value)
    for g in p.goals:
        q.add_goal(g)
    return q


def _in(q, ai):
    """The same action instance over the world problem's actions."""
    return ActionInstance(q.action(ai.action.name), ai.actual_parameters)


def check_plan(p, plan, worlds):
    """Execute each world's branch with UP's simulator; return the leaves reached (world count per leaf)."""
    leaves = {}
    for world in worlds:
        q = world_problem(p, world)
        with SequentialSimulator(problem=q) as sim:
            state = sim.get_initial_state()
            node = plan.root_node
            steps = 0
            while node is not None:
                ai = _in(q, node.action_instance)
                assert sim.is_applicable(state, ai), f"{ai} not applicable in world {world} after {steps} steps"
                state = sim.apply(state, ai)
                steps += 1
                nxt = None
                for obs, child in node.children:
                    if all(state.get_value(f).is_true() == v.is_true() for f, v in obs.items()):
                        assert nxt is None, "two children match one world"
                        nxt = child
                if nxt is None:
                    # No child: the branch ends here (after a sensing action, for this outcome only).
                    leaf = (id(node), tuple(str(state.get_value(f)) for obs, _ in node.children for f in obs))
                node = nxt
            assert sim.is_goal(state), f"the leaf after {steps} steps does not reach the goal in world {world}"
            leaves[leaf] = leaves.get(leaf, 0) + 1
    return leaves


# -- problems built with UP's API ------------------------------------------------------------


def key_problem(rooms=3):
    """The key is in one of rooms r1..r(n-1) (oneof); looking in a room tells; the robot starts in r0."""
    Room = UserType("Room")
    at = Fluent("at", BoolType(), r=Room)
    key_in = Fluent("key_in", BoolType(), r=Room)
    has_key = Fluent("has_key")
    objs = [Object(f"r{i}", Room) for i in range(rooms)]
    move = InstantaneousAction("move", x=Room, y=Room)
    x, y = move.parameters
    move.add_precondition(at(x))
    move.add_effect(at(x), False)
    move.add_effect(at(y), True)
    pick = InstantaneousAction("pick", r=Room)
    pick.add_precondition(at(pick.parameter("r")))
    pick.add_precondition(key_in(pick.parameter("r")))
    pick.add_effect(has_key, True)
    look = SensingAction("look", r=Room)
    look.add_precondition(at(look.parameter("r")))
    look.add_observed_fluent(key_in(look.parameter("r")))
    p = ContingentProblem(f"key{rooms}")
    for f in (at, key_in, has_key):
        p.add_fluent(f, default_initial_value=False)
    p.add_objects(objs)
    p.add_actions([move, pick, look])
    p.set_initial_value(at(objs[0]), True)
    p.add_oneof_initial_constraint([key_in(o) for o in objs[1:]])
    p.add_goal(has_key)
    return p


def test_engine_is_found_by_name_and_by_kind():
    p = key_problem()
    with OneshotPlanner(name="bklva") as planner:
        assert planner.name == "bklva"
    with OneshotPlanner(problem_kind=p.kind) as planner:
        assert planner.name == "bklva"
    with OneshotPlanner(name="bklva", problem_kind=p.kind) as planner:
        assert planner.name == "bklva" and planner.supports(p.kind)


@pytest.mark.parametrize("rooms", [2, 3, 5])
def test_up_built_contingent_problem_gets_a_checked_plan(rooms):
    p = key_problem(rooms)
    with OneshotPlanner(name="bklva") as planner:
        res = planner.solve(p)
    assert res.status == PlanGenerationResultStatus.SOLVED_SATISFICING
    worlds = initial_worlds(p)
    assert len(worlds) == rooms - 1
    leaves = check_plan(p, res.plan, worlds)
    # Every world reaches its own leaf: the key is in a different room in each.
    assert len(leaves) == rooms - 1 and set(leaves.values()) == {1}
    assert int(res.metrics["leaves"]) == rooms - 1


def test_unknown_and_or_constraints_and_a_known_outcome():
    """(unknown f) and (or ...) constraints; a sensing outcome the belief already knows gets one child."""
    T = UserType("T")
    p_ = Fluent("p", BoolType(), t=T)
    done = Fluent("done", BoolType(), t=T)
    a, b = Object("a", T), Object("b", T)
    sense = SensingAction("sense", t=T)
    sense.add_observed_fluent(p_(sense.parameter("t")))
    fix_t = InstantaneousAction("fix_true", t=T)
    fix_t.add_precondition(p_(fix_t.parameter("t")))
    fix_t.add_effect(done(fix_t.parameter("t")), True)
    fix_f = InstantaneousAction("fix_false", t=T)
    fix_f.add_precondition(up.shortcuts.Not(p_(fix_f.parameter("t"))))
    fix_f.add_effect(done(fix_f.parameter("t")), True)
    prob = ContingentProblem("unknowns")
    prob.add_fluent(p_, default_initial_value=False)
    prob.add_fluent(done, default_initial_value=False)
    prob.add_objects([a, b])
    prob.add_actions([sense, fix_t, fix_f])
    prob.add_unknown_initial_constraint(p_(a))
    prob.add_or_initial_constraint([p_(b), p_(a)])
    prob.add_goal(done(a))
    prob.add_goal(done(b))
    task = from_up(prob)
    assert {str(x) for x in task.problem.unknown} == {"(p a)"}
    assert [c.kind for c in task.problem.clauses] == ["or"]
    with OneshotPlanner(name="bklva") as planner:
        res = planner.solve(prob)
    assert res.status == PlanGenerationResultStatus.SOLVED_SATISFICING
    worlds = initial_worlds(prob)
    assert len(worlds) == 3
    check_plan(prob, res.plan, worlds)


def test_node_limit_is_a_clear_status():
    with OneshotPlanner(name="bklva", params={"max_nodes": 2}) as planner:
        res = planner.solve(key_problem(4))
    assert res.status == PlanGenerationResultStatus.MEMOUT and res.plan is None
    assert res.metrics["bklva_status"] == "node-limit"
    assert any("node limit (2) reached" in m.message for m in res.log_messages)


def test_unknown_engine_parameter_is_named():
    with pytest.raises(BklvaError, match="no parameter 'max_nodez' \\(did you mean 'max_nodes'\\?\\)"):
        OneshotPlanner(name="bklva", params={"max_nodez": 3})


def test_timeout_is_a_status():
    with OneshotPlanner(name="bklva") as planner:
        res = planner.solve(key_problem(4), timeout=0.0)
    assert res.status == PlanGenerationResultStatus.TIMEOUT and res.metrics["bklva_status"] == "timeout"


def test_classical_problem_gets_a_sequential_plan():
    p = key_problem(2)  # one room besides the start: the key's place is known
    q = world_problem(p, initial_worlds(p)[0])
    with OneshotPlanner(name="bklva") as planner:
        res = planner.solve(q)
    assert res.status == PlanGenerationResultStatus.SOLVED_SATISFICING
    assert [a.action.name for a in res.plan.actions] == ["move", "pick"]


# -- the closed-loop entry point ---------------------------------------------------------------


@pytest.mark.parametrize("rooms", [3, 4])
def test_closed_loop_next_action_reaches_the_goal_in_every_world(rooms):
    p = key_problem(rooms)
    for world in initial_worlds(p):
        loop = UPClosedLoop(p)
        q = world_problem(p, world)
        with SequentialSimulator(problem=q) as sim:
            state = sim.get_initial_state()
            action = loop.next_action()
            for _ in range(50):
                if action is None:
                    break
                assert sim.is_applicable(state, _in(q, action))
                state = sim.apply(state, _in(q, action))
                obs = None
                if isinstance(action.action, SensingAction):
                    f = action.action.observed_fluents[0]
                    ground_f = f.fluent()(*action.actual_parameters)
                    obs = {ground_f: state.get_value(ground_f).is_true()}
                action = loop.next_action(obs)
            assert action is None and sim.is_goal(state)


def test_closed_loop_bad_observations_are_clear_errors():
    p = key_problem(3)
    loop = UPClosedLoop(p)
    with pytest.raises(BklvaError, match="no action was given yet"):
        loop.next_action({"key_in(r1)": True})
    first = loop.next_action()
    assert first.action.name == "move"
    with pytest.raises(BklvaError, match="observes nothing"):
        loop.next_action({"key_in(r1)": True})
    look = loop.next_action()
    assert look.action.name == "look"
    with pytest.raises(BklvaError, match="does not observe"):
        loop.next_action({"at(r0)": True})
    with pytest.raises(BklvaError, match="is a sensing action: give what it observed"):
        loop.next_action()
    with pytest.raises(BklvaError, match="must be True or False"):
        loop.next_action({str(look.action.observed_fluents[0].fluent()(*look.actual_parameters)): "yes"})
    assert loop.next_action({f"key_in({look.actual_parameters[0]})": True}).action.name == "pick"


# -- unsupported features ------------------------------------------------------------------


def _with_numeric():
    p = key_problem(2)
    fuel = Fluent("fuel", RealType())
    p.add_fluent(fuel, default_initial_value=3)
    return p


def _with_int_fluent():
    p = key_problem(2)
    p.add_fluent(Fluent("count", IntType(0, 5)), default_initial_value=0)
    return p


def _with_durative():
    p = key_problem(2)
    d = DurativeAction("wait")
    d.set_fixed_duration(1)
    p.add_action(d)
    return p


def _with_costs():
    from unified_planning.model.metrics import MinimizeActionCosts

    p = key_problem(2)
    p.add_quality_metric(MinimizeActionCosts({a: 1 for a in p.actions}))
    return p


def _two_observed():
    p = key_problem(2)
    look2 = SensingAction("look2", r=p.user_type("Room"))
    look2.add_observed_fluent(p.fluent("key_in")(look2.parameter("r")))
    look2.add_observed_fluent(p.fluent("at")(look2.parameter("r")))
    p.add_action(look2)
    return p


@pytest.mark.parametrize("make, words", [
    (_with_numeric, "numeric fluents"),
    (_with_int_fluent, "bounded numeric types"),
    (_with_durative, "durative actions"),
    (_with_costs, "action costs"),
    (_two_observed, "observing 2 fluents in one sensing action"),
])
def test_unsupported_features_are_named(make, words):
    p = make()
    with pytest.raises(UnsupportedUPFeature, match=words):
        from_up(p)
    with OneshotPlanner(name="bklva") as planner:
        with pytest.raises(UnsupportedUPFeature, match=words):
            planner.solve(p)


# -- CLG instances through UP ----------------------------------------------------------------


def _canon(ct):
    """A classical task with fluents by name, so the comparison does not depend on numbering."""
    n = ct.fluents

    def lits(ls):
        return frozenset((n[i], v) for i, v in ls)

    return (frozenset(n), frozenset(n[i] for i in ct.init), lits(ct.goal),
            frozenset((a.name, lits(a.precondition), frozenset((lits(e.condition), n[e.fluent], e.value)
                                                                for e in a.effects), a.cost) for a in ct.actions),
            frozenset((n[r.head], lits(r.body)) for r in ct.axioms), frozenset(n[i] for i in ct.derived))


@needs_clg
@pytest.mark.parametrize("inst", clg_instances(), ids=instance_id)
def test_clg_instance_to_up_and_back_gives_the_same_k_translation(inst):
    task, _ = load_task(inst / "d.pddl", inst / "p.pddl")
    task = without_hidden_worlds(task)
    back = from_up(to_up(task))
    g1, g2 = ground(task), ground(back)
    assert {(c.kind, c.literals) for c in g1.clauses} == {(c.kind, c.literals) for c in g2.clauses}
    assert set(g1.uncertain) == set(g2.uncertain) and g1.facts == g2.facts
    b1, b2 = LiteralBelief.initial(g1), LiteralBelief.initial(g2)
    k1 = k_translate(g1, b1.known_true, b1.known_false)
    k2 = k_translate(g2, b2.known_true, b2.known_false)
    assert _canon(k1) == _canon(k2)


# Small enough for the brute-force enumeration above and UP's (slow) simulator.
_SMALL = ("ebtcs-10", "localize3", "unix1", "clog5")


@needs_clg
@pytest.mark.parametrize("inst", [p for p in clg_instances() if p.name in _SMALL], ids=instance_id)
def test_clg_instance_solved_through_up_and_checked_by_ups_simulator(inst):
    task, _ = load_task(inst / "d.pddl", inst / "p.pddl")
    p = to_up(without_hidden_worlds(task))
    with OneshotPlanner(name="bklva") as planner:
        res = planner.solve(p)
    assert res.status == PlanGenerationResultStatus.SOLVED_SATISFICING, res.log_messages
    leaves = check_plan(p, res.plan, initial_worlds(p, limit=100_000))
    assert sum(leaves.values()) == len(initial_worlds(p, limit=100_000))


@needs_clg
@pytest.mark.slow
@pytest.mark.parametrize("inst", clg_instances(), ids=instance_id)
def test_every_clg_instance_gets_a_plan_whose_every_world_reaches_the_goal(inst):
    """Through UP on every instance; each initial world (bklva's enumeration of the belief) walked
    down the returned UP plan with the ground model's own step function."""
    from bklva.belief.worlds import enumerate_worlds
    from bklva.pddl.ground import applicable, apply, holds
    from bklva.pddl.model import Atom

    task, _ = load_task(inst / "d.pddl", inst / "p.pddl")
    p = to_up(without_hidden_worlds(task))
    with OneshotPlanner(name="bklva") as planner:
        res = planner.solve(p)
    assert res.status == PlanGenerationResultStatus.SOLVED_SATISFICING, res.log_messages
    g = ground(from_up(p))
    worlds = enumerate_worlds(g.uncertain, g.clauses, 100_000)
    for hidden in worlds:
        state = g.initial_state(hidden)
        node = res.plan.root_node
        while node is not None:
            ai = node.action_instance
            ga = g.by_name["(" + " ".join([ai.action.name, *(str(x) for x in ai.actual_parameters)]) + ")"]
            assert applicable(ga, state)
            if ga.observe is None:
                state = apply(ga, state)
            nxt = [c for obs, c in node.children
                   if all((Atom(f.fluent().name, tuple(str(a) for a in f.args)) in state) == v.is_true()
                          for f, v in obs.items())]
            assert len(nxt) <= 1
            node = nxt[0] if nxt else None
        assert holds(g.goal, state)


def test_bundled_fetch_problem_through_up_with_renamed_names(fetch_paths):
    """fetch's predicate and room share the name 'lab': UP gets 'lab_object'; the plan still checks out."""
    task, _ = load_task(*fetch_paths)
    p = to_up(without_hidden_worlds(task))
    assert p.object("lab_object") is not None and p.fluent("lab") is not None
    with OneshotPlanner(name="bklva") as planner:
        res = planner.solve(p)
    assert res.status == PlanGenerationResultStatus.SOLVED_SATISFICING
    worlds = initial_worlds(p)
    leaves = check_plan(p, res.plan, worlds)
    assert sum(leaves.values()) == len(worlds)


def test_a_goal_no_branch_can_reach_is_unsolvable_incompletely():
    p = key_problem(3)
    p.add_goal(p.fluent("at")(p.object("r0")))
    p.add_goal(up.shortcuts.Not(p.fluent("at")(p.object("r0"))))
    with OneshotPlanner(name="bklva") as planner:
        res = planner.solve(p)
    assert res.status == PlanGenerationResultStatus.UNSOLVABLE_INCOMPLETELY and res.plan is None
    assert res.metrics["bklva_status"] == "no-plan"
    assert any("no plan from the current belief" in m.message for m in res.log_messages)


# -- UP's conventions, as its own engines follow them ---------------------------------------------

def test_satisficing_guarantee_and_selection_by_kind_find_bklva():
    from unified_planning.engines import OptimalityGuarantee

    from bklva.up import BklvaEngine

    assert BklvaEngine.satisfies(OptimalityGuarantee.SATISFICING)
    assert not BklvaEngine.satisfies(OptimalityGuarantee.SOLVED_OPTIMALLY)
    p = key_problem()
    with OneshotPlanner(problem_kind=p.kind, optimality_guarantee=OptimalityGuarantee.SATISFICING) as planner:
        assert planner.name == "bklva"
        assert planner.solve(p).status.name == "SOLVED_SATISFICING"
    with OneshotPlanner(problem_kind=p.kind, optimality_guarantee="SATISFICING") as planner:
        assert planner.name == "bklva"
    import unified_planning.exceptions as upx

    with pytest.raises(upx.UPNoSuitableEngineAvailableException):
        OneshotPlanner(problem_kind=p.kind, optimality_guarantee=OptimalityGuarantee.SOLVED_OPTIMALLY)


def test_credits_are_given():
    import io

    from unified_planning.engines import Credits

    from bklva.up import BklvaEngine

    c = BklvaEngine.get_credits()
    assert isinstance(c, Credits) and c.name == "bklva" and c.license == "MIT"
    out = io.StringIO()
    c.write_credits(out)
    assert "bklva" in out.getvalue()


@pytest.mark.parametrize("make", [_with_numeric, _with_durative, _with_costs])
def test_unsupported_problems_raise_ups_exception_types(make):
    import warnings

    import unified_planning.exceptions as upx

    from bklva.errors import BklvaError

    p = make()
    with OneshotPlanner(name="bklva") as planner:
        planner.error_on_failed_checks = True  # UP's default for an engine it selects by kind
        # UP's engines raise UPUsageError from their kind check; a feature the kind does not show
        # (a numeric fluent no condition reads) is met by the conversion instead
        with pytest.raises((upx.UPUsageError, upx.UPUnsupportedProblemTypeError)) as e:
            planner.solve(p)
        assert isinstance(e.value, BklvaError) and "not supported by bklva" in str(e.value) or \
            isinstance(e.value, upx.UPUsageError) and "bklva cannot plan" in str(e.value)
    with OneshotPlanner(name="bklva") as planner:
        planner.skip_checks = True
        with pytest.raises(upx.UPUnsupportedProblemTypeError) as e:
            planner.solve(p)
        assert isinstance(e.value, BklvaError)
    with OneshotPlanner(name="bklva") as planner:
        assert not planner.error_on_failed_checks  # UP's default for an engine named: a warning, then the engine
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with pytest.raises(upx.UPUnsupportedProblemTypeError):
                planner.solve(p)
        assert make is _with_numeric or any("cannot establish" in str(w.message) for w in caught)
