"""Ground a contingent task: actions over objects, formulas without quantifiers.

Atoms of predicates no action changes are *rigid*. A rigid atom whose initial
value is known is folded into the formulas at grounding time (so ``adj`` never
reaches the planner); a rigid atom that is uncertain (a door that may be open)
stays a fluent. The ground task is what every later stage reads: the
simulator, the belief and both translations.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from functools import cached_property

from bklva.errors import UnsupportedFeatureError
from bklva.pddl.model import (
    FALSE,
    TRUE,
    And,
    Atom,
    Clause,
    ContingentTask,
    Exists,
    Forall,
    ForallEffect,
    Formula,
    Imply,
    Literal,
    Not,
    Or,
    When,
)

# --------------------------------------------------------------------------- ground formulas


def simplify(f: Formula) -> Formula:
    """Flatten and fold constants; the result is in negation normal form over atoms."""
    return _nnf(f, True)


def _nnf(f: Formula, positive: bool) -> Formula:
    if isinstance(f, Atom):
        return f if positive else Not(f)
    if isinstance(f, Not):
        return _nnf(f.arg, not positive)
    if isinstance(f, Imply):
        return _nnf(Or((Not(f.lhs), f.rhs)), positive)
    if isinstance(f, (And, Or)):
        conj = isinstance(f, And) == positive
        parts: list[Formula] = []
        for a in f.args:
            s = _nnf(a, positive)
            if conj:
                if s == FALSE:
                    return FALSE
                if s == TRUE:
                    continue
                parts.extend(s.args if isinstance(s, And) else (s,))
            else:
                if s == TRUE:
                    return TRUE
                if s == FALSE:
                    continue
                parts.extend(s.args if isinstance(s, Or) else (s,))
        parts = list(dict.fromkeys(parts))
        if len(parts) == 1:
            return parts[0]
        return And(tuple(parts)) if conj else Or(tuple(parts))
    raise TypeError(f"not a ground formula: {f!r}")


def holds(f: Formula, state: frozenset[Atom]) -> bool:
    """Truth of a ground quantifier-free formula in a state (set of true atoms)."""
    if isinstance(f, Atom):
        return f in state
    if isinstance(f, Not):
        return not holds(f.arg, state)
    if isinstance(f, And):
        return all(holds(a, state) for a in f.args)
    if isinstance(f, Or):
        return any(holds(a, state) for a in f.args)
    if isinstance(f, Imply):
        return (not holds(f.lhs, state)) or holds(f.rhs, state)
    raise TypeError(f"not a ground formula: {f!r}")


def atoms_of(f: Formula) -> set[Atom]:
    if isinstance(f, Atom):
        return {f}
    if isinstance(f, Not):
        return atoms_of(f.arg)
    if isinstance(f, (And, Or)):
        out: set[Atom] = set()
        for a in f.args:
            out |= atoms_of(a)
        return out
    if isinstance(f, Imply):
        return atoms_of(f.lhs) | atoms_of(f.rhs)
    raise TypeError(f"not a ground formula: {f!r}")


def to_dnf(f: Formula, limit: int = 256) -> list[tuple[Literal, ...]] | None:
    """Disjunctive normal form of a simplified formula, or None when it exceeds ``limit`` terms."""
    if f == TRUE:
        return [()]
    if f == FALSE:
        return []
    if isinstance(f, Atom):
        return [(Literal(f, True),)]
    if isinstance(f, Not):
        return [(Literal(f.arg, False),)]
    if isinstance(f, Or):
        out: list[tuple[Literal, ...]] = []
        for a in f.args:
            d = to_dnf(a, limit)
            if d is None:
                return None
            out.extend(d)
            if len(out) > limit:
                return None
        return out
    if isinstance(f, And):
        acc: list[tuple[Literal, ...]] = [()]
        for a in f.args:
            d = to_dnf(a, limit)
            if d is None:
                return None
            acc = [x + y for x in acc for y in d]
            if len(acc) > limit:
                return None
        # drop contradictory terms
        return [t for t in acc if not any(l.negate() in t for l in t)]
    raise TypeError(f"not a ground formula: {f!r}")


# --------------------------------------------------------------------------- ground task


@dataclass(frozen=True)
class GroundEffect:
    """``when condition then literal``; an empty condition is unconditional."""

    condition: tuple[Literal, ...]
    literal: Literal


@dataclass(frozen=True)
class GroundAction:
    schema: str
    args: tuple[str, ...]
    precondition: Formula  # simplified, over fluents only
    effects: tuple[GroundEffect, ...]
    observe: Atom | None

    @property
    def name(self) -> str:
        """The action as a ground PDDL call, e.g. ``(move p1-1 p1-2)``."""
        return "(" + " ".join((self.schema, *self.args)) + ")"

    def __str__(self) -> str:
        return self.name


def without_hidden_worlds(task: ContingentTask) -> ContingentTask:
    """``task`` with its problem's ``(:hidden ...)`` worlds removed (what an agent may know)."""
    if not task.problem.hidden:
        return task
    return replace(task, problem=replace(task.problem, hidden=()))


@dataclass(frozen=True)
class GroundTask:
    """The whole contingent task, ground; ``source`` is the task read, less its hidden worlds."""

    source: ContingentTask
    actions: tuple[GroundAction, ...]
    fluents: tuple[Atom, ...]  # every atom whose value can vary or is unknown
    facts: frozenset[Atom]  # fluents known true initially
    uncertain: tuple[Atom, ...]  # fluents unknown initially
    clauses: tuple[Clause, ...]
    goal: Formula  # simplified, over fluents

    @cached_property
    def by_name(self) -> dict[str, GroundAction]:
        return {a.name: a for a in self.actions}

    @cached_property
    def changed(self) -> frozenset[Atom]:
        """Fluents some action effect can change."""
        return frozenset(e.literal.atom for a in self.actions for e in a.effects)

    @cached_property
    def invariant_clauses(self) -> tuple[Clause, ...]:
        """Initial clauses over atoms no action changes: they hold at every step, not just at the start."""
        return tuple(c for c in self.clauses if not any(l.atom in self.changed for l in c.literals))

    def initial_state(self, hidden_atoms: frozenset[Atom]) -> frozenset[Atom]:
        """The full initial state of the world whose uncertain atoms true are ``hidden_atoms``."""
        return frozenset(self.facts | (hidden_atoms & frozenset(self.uncertain)))


# Grounding stops with a clear message past this many ground atoms and actions built: a
# problem that large (millions of objects, or quantifiers nested so deep that they expand
# exponentially) would run for hours and exhaust memory long before a planner could use it.
MAX_GROUND_SIZE = 5_000_000
PROGRESS_EVERY = 20_000  # ground actions between two progress reports


class GroundingTooLarge(UnsupportedFeatureError):
    """The ground task would exceed MAX_GROUND_SIZE."""


def _quantified(f) -> bool:
    """Whether a formula or effect list quantifies over a type (its grounding then depends on every object of it)."""
    if isinstance(f, (Forall, Exists, ForallEffect)):
        return True
    if isinstance(f, Not):
        return _quantified(f.arg)
    if isinstance(f, (And, Or)):
        return any(_quantified(a) for a in f.args)
    if isinstance(f, Imply):
        return _quantified(f.lhs) or _quantified(f.rhs)
    if isinstance(f, When):
        return _quantified(f.condition) or any(_quantified(e) for e in f.effects)
    if isinstance(f, tuple):
        return any(_quantified(e) for e in f)
    return False


_REUSE = {"enabled": True}


def set_grounding_reuse(enabled: bool) -> None:
    """Whether ``ground(previous=...)`` reuses the earlier ground actions (default True; off: ground afresh, for comparisons)."""
    _REUSE["enabled"] = bool(enabled)


def _reusable(previous: GroundTask, task: ContingentTask) -> dict[tuple[str, tuple[str, ...]], GroundAction] | None:
    """The ground actions of ``previous`` that grounding ``task`` would build again, by (schema, args).

    ``task`` must have the same domain and extend the previous object set (same names and
    types, more objects), with the same initial facts and uncertain atoms over the old
    objects: then an action schema without quantifiers grounds, over old objects only, to
    exactly the same action as before. None when ``task`` does not extend ``previous``.
    """
    old = previous.source
    if old.domain != task.domain:
        return None
    old_objects, new_objects = old.objects, task.objects
    if any(new_objects.get(o) != t for o, t in old_objects.items()):
        return None
    old_names = frozenset(old_objects)

    def over_old(atoms):
        return frozenset(a for a in atoms if all(x in old_names for x in a.args))

    if (over_old(task.problem.facts) != over_old(old.problem.facts)
            or over_old(task.problem.uncertain_atoms()) != over_old(old.problem.uncertain_atoms())):
        return None
    return {(a.schema, a.args): a for a in previous.actions}


class _Grounder:
    def __init__(self, task: ContingentTask, progress=None, reuse=None, old_names: frozenset[str] = frozenset()):
        self.task = task
        self.progress = progress  # called with (action schema, ground actions so far)
        # (schema, args) -> ground action known from an earlier grounding of fewer objects
        # (``_reusable``); a binding of old objects only that is not in it was rejected then.
        self.reuse = reuse
        self.old_names = old_names
        self.size = 0
        self.where = "the goal"
        self._objects_of: dict[str, tuple[str, ...]] = {}
        d = task.domain
        p = task.problem
        self.changed_preds = set()
        for a in d.actions:
            self._collect_effect_preds(a.effects)
        self.uncertain = p.uncertain_atoms()
        self.facts = p.facts
        self._indexes: dict[tuple[str, int], dict[tuple[str, ...], set[str]]] = {}
        self._orders: dict[int, tuple[tuple[str, ...], dict[str, int]]] = {}

    def _collect_effect_preds(self, effects) -> None:
        for e in effects:
            if isinstance(e, Literal):
                self.changed_preds.add(e.atom.pred)
            elif isinstance(e, When):
                self._collect_effect_preds(e.effects)
            elif isinstance(e, ForallEffect):
                self._collect_effect_preds(e.effects)

    def is_fluent(self, atom: Atom) -> bool:
        return atom.pred in self.changed_preds or atom in self.uncertain

    def grow(self, n: int = 1) -> None:
        self.size += n
        if self.size > MAX_GROUND_SIZE:
            raise GroundingTooLarge(
                f"the problem grounds to more than {MAX_GROUND_SIZE:,} atoms and actions (reached while grounding "
                f"{self.where}); bklva stops here rather than run for hours: use fewer objects, or fewer nested "
                "quantifiers", path=self.task.problem.path)

    def objects_of(self, type_name: str) -> tuple[str, ...]:
        found = self._objects_of.get(type_name)
        if found is None:
            found = self._objects_of[type_name] = self.task.objects_of(type_name)
        return found

    def ground_formula(self, f: Formula, binding: dict[str, str]) -> Formula:
        """Substitute, expand quantifiers and fold rigid known atoms and equality."""
        if isinstance(f, Atom):
            self.grow()
            g = f.substitute(binding)
            if g.pred == "=":
                return TRUE if g.args[0] == g.args[1] else FALSE
            if self.is_fluent(g):
                return g
            return TRUE if g in self.facts else FALSE
        if isinstance(f, Not):
            return simplify(Not(self.ground_formula(f.arg, binding)))
        if isinstance(f, And):
            return simplify(And(tuple(self.ground_formula(a, binding) for a in f.args)))
        if isinstance(f, Or):
            return simplify(Or(tuple(self.ground_formula(a, binding) for a in f.args)))
        if isinstance(f, Imply):
            return simplify(Imply(self.ground_formula(f.lhs, binding), self.ground_formula(f.rhs, binding)))
        if isinstance(f, (Forall, Exists)):
            parts = []
            for combo in self.bindings(f.params):
                b = dict(binding)
                b.update(combo)
                parts.append(self.ground_formula(f.body, b))
            return simplify(And(tuple(parts)) if isinstance(f, Forall) else Or(tuple(parts)))
        raise TypeError(f"unexpected formula {f!r}")

    def bindings(self, params) -> list[dict[str, str]]:
        domains = [self.objects_of(t) for _, t in params]
        total = 1
        for d in domains:
            total *= len(d)
        self.grow(total)
        names = [v for v, _ in params]
        return [dict(zip(names, combo)) for combo in itertools.product(*domains)]

    def ground_effects(self, effects, binding, condition: Formula, out: list[GroundEffect], action) -> None:
        for e in effects:
            if isinstance(e, Literal):
                atom = e.atom.substitute(binding)
                if not self.is_fluent(atom):
                    continue
                dnf = to_dnf(condition)
                if dnf is None:
                    raise UnsupportedFeatureError(
                        f"action {action.name!r}: an effect condition is too large to split into conjunctions",
                        path=self.task.domain.path, line=action.line,
                    )
                for term in dnf:
                    out.append(GroundEffect(tuple(sorted(set(term), key=str)), Literal(atom, e.positive)))
            elif isinstance(e, When):
                cond = simplify(And((condition, self.ground_formula(e.condition, binding))))
                if cond != FALSE:
                    self.ground_effects(e.effects, binding, cond, out, action)
            elif isinstance(e, ForallEffect):
                for combo in self.bindings(e.params):
                    b = dict(binding)
                    b.update(combo)
                    self.ground_effects(e.effects, b, condition, out, action)

    # Rigid atoms looked up by all their arguments but one: where a precondition names such an
    # atom over the parameter being bound (``(adj ?i ?j)`` with ?i bound), the objects that can
    # make it hold are read from an index of the initial atoms instead of trying every object of
    # the type (a 40 x 40 grid has 1,600 cells, so 2.56 million pairs to try for ``move``).

    def _split_checks(self, lits: list[Formula], var: str) -> tuple[list[Atom], list[Formula]]:
        """``lits`` split into rigid positive atoms naming ``var`` once (looked up) and the rest."""
        indexed, rest = [], []
        for lit in lits:
            if (isinstance(lit, Atom) and lit.pred != "=" and lit.pred not in self.changed_preds
                    and lit.args.count(var) == 1):
                indexed.append(lit)
            else:
                rest.append(lit)
        return indexed, rest

    def _index(self, pred: str, k: int) -> dict[tuple[str, ...], set[str]]:
        """For ``pred`` and argument place ``k``: the other arguments -> the objects at ``k``
        of the atoms that are not known false (initially true, or uncertain)."""
        key = (pred, k)
        found = self._indexes.get(key)
        if found is None:
            found = self._indexes[key] = {}
            for atoms in (self.facts, self.uncertain):
                for at in atoms:
                    if at.pred == pred and len(at.args) > k:
                        found.setdefault(at.args[:k] + at.args[k + 1:], set()).add(at.args[k])
        return found

    def _lookup(self, lit: Atom, binding: dict[str, str]) -> set[str]:
        var = next(x for x in lit.args if x.startswith("?") and x not in binding)
        k = lit.args.index(var)
        others = tuple(binding.get(x, x) for j, x in enumerate(lit.args) if j != k)
        return self._index(lit.pred, k).get(others, set())

    def _candidates(self, lits: list[Atom], binding: dict[str, str], domain: tuple[str, ...]) -> list[str]:
        """The objects of ``domain`` (in its order) for which every atom of ``lits`` may hold."""
        allowed = set.intersection(*(self._lookup(lit, binding) for lit in lits))
        self.grow(len(domain) - len(allowed))  # the atoms not built, counted as if they had been
        if len(allowed) * 8 < len(domain):
            order = self._order_in(domain)
            return sorted((o for o in allowed if o in order), key=order.__getitem__)
        return [o for o in domain if o in allowed]

    def _order_in(self, domain: tuple[str, ...]) -> dict[str, int]:
        found = self._orders.get(id(domain))
        if found is None or found[0] is not domain:
            found = self._orders[id(domain)] = (domain, {o: i for i, o in enumerate(domain)})
        return found[1]

    def _may_hold(self, lit: Atom, binding: dict[str, str]) -> bool:
        """``ground_formula(lit) != FALSE`` for an atom of ``_split_checks``, counted alike."""
        return self.ground_formula(lit, binding) != FALSE

    def ground_actions(self) -> list[GroundAction]:
        out = []
        for a in self.task.domain.actions:
            self.where = f"action {a.name!r}"
            # Bind parameters one at a time, rejecting a partial binding as soon as a
            # rigid top-level precondition literal over bound parameters is false.
            top = a.precondition.args if isinstance(a.precondition, And) else (a.precondition,)
            checks: list[list[Formula]] = [[] for _ in a.params]
            pos = {v: i for i, (v, _) in enumerate(a.params)}
            for lit in top:
                atom = lit.arg if isinstance(lit, Not) else lit
                if not a.params or not isinstance(atom, Atom):
                    continue
                variables = [x for x in atom.args if x.startswith("?")]
                if all(v in pos for v in variables):
                    checks[max((pos[v] for v in variables), default=0)].append(lit)
            domains = [self.objects_of(t) for _, t in a.params]
            # only schemas without quantifiers ground over old objects as they did before
            reuse = self.reuse if self.reuse is not None and not _quantified((a.precondition, a.effects)) else None
            old_names = self.old_names
            indexed, checks = zip(*(self._split_checks(c, a.params[i][0]) for i, c in enumerate(checks))) \
                if a.params else ((), ())

            def extend(i: int, binding: dict[str, str], old: bool):
                if i == len(a.params):
                    yield dict(binding), old
                    return
                var = a.params[i][0]
                objects = domains[i]
                if indexed[i] and not old:
                    objects = self._candidates(indexed[i], binding, objects)
                for obj in objects:
                    binding[var] = obj
                    still_old = old and obj in old_names
                    # a prefix of old objects is decided by the earlier grounding once complete
                    # (the checks are conjuncts of the precondition, which the full binding reads)
                    if still_old or (all(self._may_hold(c, binding) for c in indexed[i])
                                     and all(self.ground_formula(c, binding) != FALSE for c in checks[i])):
                        yield from extend(i + 1, binding, still_old)
                    del binding[var]

            for binding, old in extend(0, {}, reuse is not None):
                if old:
                    known = reuse.get((a.name, tuple(binding[v] for v, _ in a.params)))
                    if known is not None:
                        out.append(known)
                        self.grow()
                    continue
                pre = self.ground_formula(a.precondition, binding)
                if pre == FALSE:
                    continue
                effects: list[GroundEffect] = []
                self.ground_effects(a.effects, binding, TRUE, effects, a)
                observe = None
                if a.observe is not None:
                    observe = a.observe.substitute(binding)
                    if not self.is_fluent(observe):
                        continue  # sensing a rigid, known atom tells nothing
                args = tuple(binding[v] for v, _ in a.params)
                out.append(GroundAction(a.name, args, pre, tuple(dict.fromkeys(effects)), observe))
                self.grow()
                if self.progress is not None and len(out) % PROGRESS_EVERY == 0:
                    self.progress(a.name, len(out))
        return out


def _atom_key(a: Atom) -> tuple:
    return (a.pred, a.args)  # the order of Atom's own comparison, without its Python-level __lt__


def add_action_atoms(atoms: set[Atom], actions) -> set[Atom]:
    """Adds to ``atoms`` every atom the ground ``actions`` read, change or observe; returns ``atoms``."""
    for act in actions:
        atoms |= atoms_of(act.precondition)
        for e in act.effects:
            atoms.add(e.literal.atom)
            atoms.update(l.atom for l in e.condition)
        if act.observe is not None:
            atoms.add(act.observe)
    return atoms


def ground(task: ContingentTask, *, progress=None, previous: GroundTask | None = None) -> GroundTask:
    """Ground every action, the goal and the initial belief of ``task``.

    ``progress(schema, n)`` is called every PROGRESS_EVERY ground actions (for large
    problems). Raises GroundingTooLarge past MAX_GROUND_SIZE atoms and actions.

    ``previous``: a grounding of the same domain over fewer objects (an agent that has just
    discovered objects). Where ``task`` extends it (``_reusable``), the ground actions of
    quantifier-free schemas over old objects are taken from it instead of being ground again;
    the result is the same task as without ``previous``, in the same order.
    """
    reuse = _reusable(previous, task) if previous is not None and _REUSE["enabled"] else None
    g = _Grounder(task, progress, reuse, frozenset(previous.source.objects) if reuse is not None else frozenset())
    actions = g.ground_actions()
    g.where = "the goal"
    goal = g.ground_formula(task.problem.goal, {})
    fluents: set[Atom] = set(g.uncertain)
    fluents.update(a for a in task.problem.facts if g.is_fluent(a))
    add_action_atoms(fluents, actions)
    fluents |= atoms_of(goal)
    return GroundTask(
        # The ground task is what the agent plans with: it carries the problem without its
        # (:hidden ...) true worlds, so no agent can read them from its own inputs.
        source=without_hidden_worlds(task),
        actions=tuple(actions),
        fluents=tuple(sorted(fluents, key=_atom_key)),
        facts=frozenset(a for a in task.problem.facts if a in fluents),
        uncertain=tuple(sorted(g.uncertain, key=_atom_key)),
        clauses=task.problem.clauses,
        goal=goal,
    )


# --------------------------------------------------------------------------- dynamics


def applicable(action: GroundAction, state: frozenset[Atom]) -> bool:
    return holds(action.precondition, state)


def apply(action: GroundAction, state: frozenset[Atom]) -> frozenset[Atom]:
    """The successor state; effect conditions read the old state and adds win over deletes."""
    adds = set()
    dels = set()
    for e in action.effects:
        if all((c.atom in state) == c.positive for c in e.condition):
            (adds if e.literal.positive else dels).add(e.literal.atom)
    if not adds and not dels:
        return state
    return frozenset((state - dels) | adds)
