"""Conversions between unified-planning's contingent problems and bklva's model.

``from_up(problem)`` turns a UP ``ContingentProblem`` (or a classical ``Problem``) into a
``bklva.pddl.model.ContingentTask``; ``to_up(task)`` builds the UP problem of a bklva task
(a CLG file read with ``bklva.pddl.reader.load_task``, say). What bklva's model has no room
for is refused with ``UnsupportedUPFeature``, naming the feature and where it occurs:
numeric, object-valued or real/int fluents and parameters, durative actions and time,
action costs and other quality metrics, hierarchical, multi-agent and scheduling problems,
trajectory constraints, increase/decrease effects, effects that assign a fluent's value,
sensing actions that observe more than one fluent or also change the world, and hidden
fluents constrained by anything but fluents and their negations.

Names: PDDL lets a predicate, a type, an action and an object share a name (fetch's
predicate and room ``lab``); UP does not, so ``to_up`` keeps predicate names and gives a
clashing type, action or object a suffix (``lab_object``), which ``from_up`` keeps.
UP parameters and variables ``x`` are bklva's ``?x``; type ``object`` is the root
type on both sides (``to_up`` creates a UP type ``object`` above every root type, and
``from_up`` maps a UP type ``object`` without a father to bklva's root).
"""

from __future__ import annotations

from collections import OrderedDict

import unified_planning.model as upm
from unified_planning.environment import Environment, get_environment
from unified_planning.exceptions import UPUnsupportedProblemTypeError, UPUsageError

from bklva.errors import UnsupportedFeatureError
from bklva.pddl.model import (
    OBJECT, TRUE, Action, And, Atom, Clause, ContingentTask, Domain, Exists, Forall, ForallEffect, Formula,
    Imply, Literal, Not, Or, Problem, When,
)


class UnsupportedUPFeature(UnsupportedFeatureError, UPUnsupportedProblemTypeError):
    """A unified-planning problem uses something bklva's contingent model does not have.

    Both a bklva error and UP's own ``UPUnsupportedProblemTypeError`` (a ``UPException``), so
    code written for UP's engines catches it as it catches theirs.
    """


class UnsupportedUPKind(UnsupportedUPFeature, UPUsageError):
    """The problem's kind is not one bklva supports, found by the engine's check before solving:
    UP's engines raise ``UPUsageError`` there ("We cannot establish whether ... can solve this
    problem!"); bklva raises this subclass of it, naming the features."""


# Problem-kind features bklva handles; every other feature set on a problem's kind is refused.
SUPPORTED_FEATURES = frozenset({
    "ACTION_BASED", "CONTINGENT", "FLAT_TYPING", "HIERARCHICAL_TYPING",
    "NEGATIVE_CONDITIONS", "DISJUNCTIVE_CONDITIONS", "EQUALITIES", "EXISTENTIAL_CONDITIONS",
    "UNIVERSAL_CONDITIONS", "CONDITIONAL_EFFECTS", "FORALL_EFFECTS",
})

# What each refused feature means, for the message.
_FEATURE_WORDS = {
    "SIMPLE_NUMERIC_PLANNING": "numeric planning", "GENERAL_NUMERIC_PLANNING": "numeric planning",
    "INT_FLUENTS": "numeric fluents", "REAL_FLUENTS": "numeric fluents", "NUMERIC_FLUENTS": "numeric fluents",
    "OBJECT_FLUENTS": "object-valued fluents", "CONTINUOUS_TIME": "durative actions",
    "DISCRETE_TIME": "durative actions", "TIMED_EFFECTS": "timed effects", "TIMED_GOALS": "timed goals",
    "INTERMEDIATE_CONDITIONS_AND_EFFECTS": "durative actions", "DURATION_INEQUALITIES": "durative actions",
    "PROCESSES": "processes", "EVENTS": "events",
    "INCREASE_EFFECTS": "increase effects", "DECREASE_EFFECTS": "decrease effects",
    "ACTIONS_COST": "action costs", "FINAL_VALUE": "quality metrics", "MAKESPAN": "quality metrics",
    "PLAN_LENGTH": "quality metrics", "OVERSUBSCRIPTION": "oversubscription goals",
    "HIERARCHICAL": "hierarchical (HTN) problems", "ACTION_BASED_MULTI_AGENT": "multi-agent problems",
    "SCHEDULING": "scheduling problems", "TAMP": "task and motion planning problems",
    "TRAJECTORY_CONSTRAINTS": "trajectory constraints", "STATE_INVARIANTS": "state invariants",
    "FLUENTS_IN_BOOLEAN_ASSIGNMENTS": "effects that assign a fluent's value",
    "STATIC_FLUENTS_IN_BOOLEAN_ASSIGNMENTS": "effects that assign a fluent's value",
    "BOOL_FLUENT_PARAMETERS": "boolean fluent parameters", "BOOL_ACTION_PARAMETERS": "boolean action parameters",
    "BOUNDED_INT_ACTION_PARAMETERS": "integer action parameters",
    "UNBOUNDED_INT_ACTION_PARAMETERS": "integer action parameters",
    "REAL_ACTION_PARAMETERS": "real action parameters", "BOUNDED_INT_FLUENT_PARAMETERS": "integer fluent parameters",
    "SIMULATED_EFFECTS": "simulated effects", "BOUNDED_TYPES": "bounded numeric types",
}


def unsupported_features(problem) -> list[str]:
    """The features of ``problem``'s kind bklva does not handle, each as ``NAME (what it is)``."""
    out = []
    for feature in sorted(problem.kind.features):
        if feature not in SUPPORTED_FEATURES:
            words = _FEATURE_WORDS.get(feature)
            out.append(f"{feature} ({words})" if words else feature)
    return out


def check_supported(problem, error: type[UnsupportedUPFeature] = UnsupportedUPFeature) -> None:
    bad = unsupported_features(problem)
    if bad:
        raise error(f"bklva cannot plan for UP problem {problem.name!r}: it uses {', '.join(bad)}")


# -- UP -> bklva ---------------------------------------------------------------------------


def _var(name: str) -> str:
    return name if name.startswith("?") else "?" + name


class _FromUP:
    def __init__(self, problem):
        self.problem = problem

    def fail(self, what: str, where: str):
        raise UnsupportedUPFeature(f"UP problem {self.problem.name!r}: {where}: {what} is not supported by bklva")

    def term(self, node, where: str) -> str:
        if node.is_parameter_exp():
            return _var(node.parameter().name)
        if node.is_variable_exp():
            return _var(node.variable().name)
        if node.is_object_exp():
            return node.object().name
        self.fail(f"the term {node} (only objects, parameters and variables)", where)

    def atom(self, node, where: str) -> Atom:
        if not node.is_fluent_exp():
            self.fail(f"{node} where a fluent was expected", where)
        fluent = node.fluent()
        if not fluent.type.is_bool_type():
            self.fail(f"the non-boolean fluent {fluent.name}", where)
        return Atom(fluent.name, tuple(self.term(a, where) for a in node.args))

    def literal(self, node, where: str) -> Literal:
        if node.is_not():
            return Literal(self.atom(node.arg(0), where), False)
        return Literal(self.atom(node, where), True)

    def formula(self, node, where: str) -> Formula:
        if node.is_bool_constant():
            return TRUE if node.is_true() else Or(())
        if node.is_fluent_exp():
            return self.atom(node, where)
        if node.is_not():
            return Not(self.formula(node.arg(0), where))
        if node.is_and():
            return And(tuple(self.formula(a, where) for a in node.args))
        if node.is_or():
            return Or(tuple(self.formula(a, where) for a in node.args))
        if node.is_implies():
            return Imply(self.formula(node.arg(0), where), self.formula(node.arg(1), where))
        if node.is_iff():
            a, b = (self.formula(x, where) for x in node.args)
            return And((Imply(a, b), Imply(b, a)))
        if node.is_equals():
            return Atom("=", tuple(self.term(a, where) for a in node.args))
        if node.is_forall() or node.is_exists():
            params = tuple((_var(v.name), self.type_name(v.type, where)) for v in node.variables())
            body = self.formula(node.arg(0), where)
            return Forall(params, body) if node.is_forall() else Exists(params, body)
        self.fail(f"the expression {node}", where)

    def type_name(self, t, where: str) -> str:
        if not t.is_user_type():
            self.fail(f"the type {t}", where)
        return t.name

    def effects(self, action, where: str) -> tuple:
        out = []
        for e in action.effects:
            if not e.is_assignment():
                self.fail(f"the {'increase' if e.is_increase() else 'decrease'} effect {e}", where)
            if not e.value.is_bool_constant():
                self.fail(f"the effect {e}, which assigns a fluent's value", where)
            item = Literal(self.atom(e.fluent, where), e.value.is_true())
            if not e.condition.is_true():
                item = When(self.formula(e.condition, where), (item,))
            if e.forall:
                item = ForallEffect(tuple((_var(v.name), self.type_name(v.type, where)) for v in e.forall), (item,))
            out.append(item)
        return tuple(out)

    def action(self, a) -> Action:
        where = f"action {a.name}"
        if not isinstance(a, upm.InstantaneousAction):
            self.fail(f"a {type(a).__name__}", where)
        params = tuple((_var(p.name), self.type_name(p.type, where)) for p in a.parameters)
        pre = [self.formula(c, where) for c in a.preconditions]
        precondition = pre[0] if len(pre) == 1 else And(tuple(pre))
        observe = None
        if isinstance(a, upm.SensingAction) and a.observed_fluents:
            if len(a.observed_fluents) > 1:
                self.fail(f"observing {len(a.observed_fluents)} fluents in one sensing action (bklva's observe one)",
                          where)
            if a.effects:
                self.fail("a sensing action with effects", where)
            observe = self.atom(a.observed_fluents[0], where)
            if not observe.is_ground and any(x not in {p for p, _ in params} for x in observe.args if x.startswith("?")):
                self.fail(f"observing {observe}, which names a variable that is not a parameter", where)
        return Action(a.name, params, precondition, () if observe else self.effects(a, where), observe)

    def convert(self) -> ContingentTask:
        p = self.problem
        check_supported(p)
        types: dict[str, str] = {}
        for t in p.user_types:
            if t.name == OBJECT and t.father is None:
                continue
            types[t.name] = t.father.name if t.father is not None else OBJECT
        predicates = {}
        for f in p.fluents:
            if f.type.is_int_type() or f.type.is_real_type():
                self.fail(f"the numeric fluent {f.name} ({f.type}; numeric fluents)", "fluents")
            if not f.type.is_bool_type():
                self.fail(f"the object-valued fluent {f.name} ({f.type}; object-valued fluents)", "fluents")
            predicates[f.name] = tuple(self.type_name(s.type, f"fluent {f.name}") for s in f.signature)
        actions = tuple(self.action(a) for a in p.actions)
        objects = {o.name: self.type_name(o.type, f"object {o.name}") for o in p.all_objects}
        hidden_atoms: set[Atom] = set()
        unknown: set[Atom] = set()
        clauses: list[Clause] = []
        if isinstance(p, upm.ContingentProblem):
            for node in p.hidden_fluents:
                hidden_atoms.add(self.literal(node, "hidden fluents").atom)
            for kind, groups in (("oneof", p.oneof_constraints), ("or", p.or_constraints)):
                for group in groups:
                    lits = tuple(self.literal(n, f"an initial {kind} constraint") for n in group)
                    if kind == "or" and len(lits) == 2 and lits[0].atom == lits[1].atom and lits[0].positive != lits[1].positive:
                        unknown.add(lits[0].atom)  # add_unknown_initial_constraint: (or (not f) f)
                    else:
                        clauses.append(Clause(kind, lits))
        try:
            values = p.initial_values
        except Exception:  # a fluent without a default and without explicit values: closed world
            values = p.explicit_initial_values
        facts = set()
        for node, value in values.items():
            if not value.is_bool_constant():
                self.fail(f"the initial value {node} := {value}", "initial state")
            atom = self.atom(node, "initial state")
            if value.is_true() and atom not in hidden_atoms:
                facts.add(atom)
        goals = [self.formula(g, "goal") for g in p.goals]
        goal = goals[0] if len(goals) == 1 else And(tuple(goals))
        domain = Domain(p.name, (":strips", ":typing", ":adl"), types, {}, predicates, actions)
        problem = Problem(p.name, p.name, objects, frozenset(facts), frozenset(unknown), tuple(clauses), goal)
        return ContingentTask(domain, problem, dict(objects))


def from_up(problem) -> ContingentTask:
    """The bklva task of a UP ``ContingentProblem`` (or classical ``Problem``); see the module docstring."""
    return _FromUP(problem).convert()


# -- bklva -> UP ---------------------------------------------------------------------------


class _ToUP:
    def __init__(self, task: ContingentTask, env: Environment):
        self.task = task
        self.env = env
        self.em = env.expression_manager
        self.types: dict[str, upm.Type] = {}
        self.fluents: dict[str, upm.Fluent] = {}
        self.objects: dict[str, upm.Object] = {}
        self.used: set[str] = set(task.domain.predicates)

    def unique(self, name: str, kind: str) -> str:
        """``name``, or ``name_kind`` where a fluent or an earlier element has the name (UP needs unique names)."""
        out = name
        n = 1
        while out in self.used:
            out = f"{name}_{kind}" if n == 1 else f"{name}_{kind}{n}"
            n += 1
        self.used.add(out)
        return out

    def type(self, name: str):
        if name in self.types:
            return self.types[name]
        if name == OBJECT:
            t = self.env.type_manager.UserType(self.unique(OBJECT, "type"))
        else:
            parent = self.task.domain.types.get(name, OBJECT)
            father = self.type(parent)
            t = self.env.type_manager.UserType(self.unique(name, "type"), father)
        self.types[name] = t
        return t

    def term(self, arg: str, scope: dict):
        if arg.startswith("?"):
            return self.em.auto_promote(scope[arg])[0]
        return self.em.ObjectExp(self.objects[arg])

    def atom(self, a: Atom, scope: dict):
        if a.pred == "=":
            return self.em.Equals(*(self.term(x, scope) for x in a.args))
        return self.fluents[a.pred](*(self.term(x, scope) for x in a.args))

    def formula(self, f: Formula, scope: dict):
        em = self.em
        if isinstance(f, Atom):
            return self.atom(f, scope)
        if isinstance(f, Not):
            return em.Not(self.formula(f.arg, scope))
        if isinstance(f, And):
            return em.And(*(self.formula(a, scope) for a in f.args)) if f.args else em.TRUE()
        if isinstance(f, Or):
            return em.Or(*(self.formula(a, scope) for a in f.args)) if f.args else em.FALSE()
        if isinstance(f, Imply):
            return em.Implies(self.formula(f.lhs, scope), self.formula(f.rhs, scope))
        if isinstance(f, (Forall, Exists)):
            vs = [upm.Variable(v[1:], self.type(t), self.env) for v, t in f.params]
            inner = {**scope, **{v: x for (v, _), x in zip(f.params, vs)}}
            body = self.formula(f.body, inner)
            return em.Forall(body, *vs) if isinstance(f, Forall) else em.Exists(body, *vs)
        raise TypeError(f"not a formula: {f!r}")

    def add_effects(self, action, items, scope: dict, conditions: tuple, forall: tuple) -> None:
        for item in items:
            if isinstance(item, Literal):
                cond = self.em.And(*conditions) if conditions else self.em.TRUE()
                action.add_effect(self.atom(item.atom, scope), item.positive, cond, forall)
            elif isinstance(item, When):
                self.add_effects(action, item.effects, scope, conditions + (self.formula(item.condition, scope),),
                                 forall)
            elif isinstance(item, ForallEffect):
                vs = [upm.Variable(v[1:], self.type(t), self.env) for v, t in item.params]
                inner = {**scope, **{v: x for (v, _), x in zip(item.params, vs)}}
                self.add_effects(action, item.effects, inner, conditions, forall + tuple(vs))

    def convert(self):
        task, d, pr = self.task, self.task.domain, self.task.problem
        problem = upm.ContingentProblem(pr.name, self.env)
        self.type(OBJECT)
        for t in d.types:
            self.type(t)
        for name, arg_types in d.predicates.items():
            sig = OrderedDict((f"p{i}", self.type(t)) for i, t in enumerate(arg_types))
            f = upm.Fluent(name, self.env.type_manager.BoolType(), sig, self.env)
            self.fluents[name] = f
            problem.add_fluent(f, default_initial_value=False)
        for name, t in sorted(task.objects.items()):
            o = upm.Object(self.unique(name, "object"), self.type(t), self.env)
            self.objects[name] = o
            problem.add_object(o)
        for a in d.actions:
            params = OrderedDict((v[1:], self.type(t)) for v, t in a.params)
            cls = upm.SensingAction if a.is_sensing else upm.InstantaneousAction
            ua = cls(self.unique(a.name, "action"), params, self.env)
            scope = {v: ua.parameter(v[1:]) for v, _ in a.params}
            if a.precondition != TRUE:
                ua.add_precondition(self.formula(a.precondition, scope))
            if a.is_sensing:
                ua.add_observed_fluent(self.atom(a.observe, scope))
            else:
                self.add_effects(ua, a.effects, scope, (), ())
            problem.add_action(ua)
        for atom in sorted(pr.facts):
            problem.set_initial_value(self.atom(atom, {}), True)
        for atom in sorted(pr.unknown):
            problem.add_unknown_initial_constraint(self.atom(atom, {}))
        for c in pr.clauses:
            lits = [self.atom(l.atom, {}) if l.positive else self.em.Not(self.atom(l.atom, {})) for l in c.literals]
            (problem.add_oneof_initial_constraint if c.kind == "oneof" else problem.add_or_initial_constraint)(lits)
        goal = pr.goal
        for g in (goal.args if isinstance(goal, And) else (goal,)):
            problem.add_goal(self.formula(g, {}))
        return problem


def to_up(task: ContingentTask, environment: Environment | None = None):
    """The UP ``ContingentProblem`` of a bklva task (hidden worlds are not part of it)."""
    return _ToUP(task, environment or get_environment()).convert()
