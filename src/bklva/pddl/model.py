"""A typed, immutable model of contingent PDDL domains and problems.

Formulas and effects are small frozen dataclasses; the same ``Atom`` class
serves lifted atoms (arguments that start with ``?`` are variables) and
ground atoms (every argument an object name).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union

OBJECT = "object"


@dataclass(frozen=True, order=True)
class Atom:
    """``(pred arg1 ... argn)``; ``=`` is the equality predicate."""

    pred: str
    args: tuple[str, ...] = ()

    def __str__(self) -> str:
        return "(" + " ".join((self.pred, *self.args)) + ")"

    def substitute(self, binding: dict[str, str]) -> "Atom":
        return Atom(self.pred, tuple(binding.get(a, a) for a in self.args))

    @property
    def is_ground(self) -> bool:
        return not any(a.startswith("?") for a in self.args)


@dataclass(frozen=True)
class Not:
    arg: "Formula"


@dataclass(frozen=True)
class And:
    args: tuple["Formula", ...]


@dataclass(frozen=True)
class Or:
    args: tuple["Formula", ...]


@dataclass(frozen=True)
class Imply:
    lhs: "Formula"
    rhs: "Formula"


@dataclass(frozen=True)
class Forall:
    params: tuple[tuple[str, str], ...]
    body: "Formula"


@dataclass(frozen=True)
class Exists:
    params: tuple[tuple[str, str], ...]
    body: "Formula"


Formula = Union[Atom, Not, And, Or, Imply, Forall, Exists]

TRUE: Formula = And(())
FALSE: Formula = Or(())


def subformulas(f: "Formula"):
    """Every node of a formula, ``f`` first (depth first)."""
    yield f
    if isinstance(f, Not):
        yield from subformulas(f.arg)
    elif isinstance(f, (And, Or)):
        for a in f.args:
            yield from subformulas(a)
    elif isinstance(f, Imply):
        yield from subformulas(f.lhs)
        yield from subformulas(f.rhs)
    elif isinstance(f, (Forall, Exists)):
        yield from subformulas(f.body)


@dataclass(frozen=True)
class Literal:
    """An atom or its negation, as found in effects and initial clauses."""

    atom: Atom
    positive: bool = True

    def __str__(self) -> str:
        return str(self.atom) if self.positive else f"(not {self.atom})"

    def negate(self) -> "Literal":
        return Literal(self.atom, not self.positive)


@dataclass(frozen=True)
class When:
    """Conditional effect ``(when condition effects)``."""

    condition: Formula
    effects: tuple["EffectItem", ...]


@dataclass(frozen=True)
class ForallEffect:
    params: tuple[tuple[str, str], ...]
    effects: tuple["EffectItem", ...]


EffectItem = Union[Literal, When, ForallEffect]


@dataclass(frozen=True)
class Action:
    """An action schema; a sensing action has ``observe`` set and no effects."""

    name: str
    params: tuple[tuple[str, str], ...]
    precondition: Formula
    effects: tuple[EffectItem, ...]
    observe: Atom | None
    line: int | None = None

    @property
    def is_sensing(self) -> bool:
        return self.observe is not None


@dataclass(frozen=True)
class StateVariable:
    """A multi-valued state variable: ``(:variable (name ?x - t) value...)`` in LW1's dialect.

    Each value is an atom over the variable's parameters and its own quantified variables
    (``(forall (?l - loc) (at ?x ?l))`` gives one value per location); in every state exactly
    one value of each ground variable holds."""

    name: str
    params: tuple[tuple[str, str], ...]
    values: tuple[tuple[tuple[tuple[str, str], ...], Atom], ...]  # (quantified variables, atom)
    line: int | None = None
    # per value, a condition over what a problem states that limits it ('(when C atom)'); () if none
    filters: tuple["Formula | None", ...] = ()
    # 'such-that C': the variable exists only for the bindings of its parameters where C holds
    condition: "Formula | None" = None


@dataclass(frozen=True)
class SensedCondition:
    """An atom ``(pred ?x...)`` that stands for a sensed condition.

    LW1's sensing models may sense a formula (``(exists (?q) (and (secret ?q) (lt ?q ?p)))``);
    bklva senses atoms, so the formula gets an atom of its own, tied to it by initial clauses
    and kept equal to it by the actions that change what it depends on (bklva.pddl.lw1)."""

    pred: str
    params: tuple[tuple[str, str], ...]
    condition: Formula
    line: int | None = None
    # the condition of the negative model (where the atom is false), where the file gives one
    negation: "Formula | None" = None


@dataclass(frozen=True)
class Domain:
    name: str
    requirements: tuple[str, ...]
    types: dict[str, str]  # type -> parent type; "object" is the root
    constants: dict[str, str]  # name -> type
    predicates: dict[str, tuple[str, ...]]  # name -> argument types
    actions: tuple[Action, ...]
    path: str | None = None
    # Multi-valued state variables of a domain written in LW1's dialect (bklva.pddl.lw1): a
    # problem gives each ground variable exactly one of its values (a oneof clause when unknown).
    variables: tuple["StateVariable", ...] = ()
    # Sensing conditions of more than one literal in LW1's dialect, each sensed as an atom of its own.
    conditions: tuple["SensedCondition", ...] = ()
    # LW1's dialect senses every model of an action at once, as part of the action: each
    # entry (schema, origin, n) says that ground actions of ``schema`` whose first ``n``
    # arguments agree belong to one execution of the LW1 action ``origin`` (its sensing
    # actions, and the action itself where it also acts), so they observe together.
    sensing_groups: tuple[tuple[str, str, int], ...] = ()
    # "lw1" for a domain written in LW1's dialect (read by bklva.pddl.lw1), else "pddl"
    dialect: str = "pddl"

    def sensing_group(self, schema: str) -> tuple[str, int] | None:
        """``(origin, n)`` of an action schema that senses together with others (see ``sensing_groups``)."""
        for s, origin, n in self.sensing_groups:
            if s == schema:
                return origin, n
        return None

    def action(self, name: str) -> Action:
        for a in self.actions:
            if a.name == name:
                return a
        raise KeyError(name)

    def type_hierarchy(self) -> str:
        """The types in PDDL style, one line per parent: ``child1 child2 - parent``."""
        children: dict[str, list[str]] = {}
        for t, parent in sorted(self.types.items()):
            children.setdefault(parent, []).append(t)
        return "\n".join(f"{' '.join(kids)} - {parent}" for parent, kids in sorted(children.items()))

    def is_subtype(self, sub: str, sup: str) -> bool:
        seen = set()
        t = sub
        while t not in seen:
            if t == sup:
                return True
            seen.add(t)
            if t == OBJECT:
                break
            t = self.types.get(t, OBJECT)
        return sup == OBJECT


@dataclass(frozen=True)
class Clause:
    """An initial-state constraint: ``oneof`` (exactly one) or ``or`` (at least one)."""

    kind: str  # "oneof" | "or"
    literals: tuple[Literal, ...]
    line: int | None = None

    def __str__(self) -> str:
        return "(" + " ".join((self.kind, *(str(lit) for lit in self.literals))) + ")"


@dataclass(frozen=True)
class HiddenWorld:
    """One true world: the atoms of the uncertain part that hold in it."""

    atoms: frozenset[Atom]
    path: str | None = None
    line: int | None = None


@dataclass(frozen=True)
class Problem:
    name: str
    domain_name: str
    objects: dict[str, str]  # name -> type (problem objects only)
    facts: frozenset[Atom]  # atoms known true initially
    unknown: frozenset[Atom]  # atoms declared (unknown ...)
    clauses: tuple[Clause, ...]
    goal: Formula
    hidden: tuple[HiddenWorld, ...] = ()
    path: str | None = None
    goal_line: int | None = None
    # LW1's sensed conditions: (atom, ground value) in the order to evaluate them in a hidden
    # world, the value a Literal, a bool or ("and" | "or", [values]) (bklva.pddl.lw1)
    derived: tuple = ()

    def uncertain_atoms(self) -> frozenset[Atom]:
        """Atoms whose initial value is not known: declared unknown or named by a clause."""
        atoms = set(self.unknown)
        for clause in self.clauses:
            atoms.update(lit.atom for lit in clause.literals)
        return frozenset(atoms)


@dataclass(frozen=True)
class ContingentTask:
    """A domain and a problem read together, with the full object table."""

    domain: Domain
    problem: Problem
    objects: dict[str, str] = field(default_factory=dict)  # constants and objects -> type

    def objects_of(self, type_name: str) -> tuple[str, ...]:
        return tuple(sorted(o for o, t in self.objects.items() if self.domain.is_subtype(t, type_name)))
