"""The classical task both translations produce, and the map back to real actions.

Fluents are numbered; literals are ``(fluent, value)`` pairs. Derived
fluents (axioms) hold knowledge that is a conjunction or disjunction of
other fluents - a goal with ``or``, or "known" in the world-tagged
translation. Everything here is immutable; the planner writes it as PDDL or
as a SAS+ file.
"""

from __future__ import annotations

import re
from functools import lru_cache
from dataclasses import dataclass, replace

from bklva.pddl.ground import GroundAction
from bklva.pddl.model import Atom, Clause

Lit = tuple[int, bool]


@dataclass(frozen=True)
class CEffect:
    condition: tuple[Lit, ...]
    fluent: int
    value: bool


@dataclass(frozen=True)
class Origin:
    """What a compiled action means for the robot.

    ``kind`` is ``"act"`` (a real action), ``"sense"`` (a real sensing action,
    with the outcome the plan assumes in ``value``) or ``"infer"`` (a step of
    reasoning that executes nothing).
    """

    kind: str
    action: GroundAction | None = None
    value: bool | None = None
    clause: Clause | None = None

    @property
    def executes(self) -> bool:
        return self.kind != "infer"

    def __str__(self) -> str:
        if self.kind == "infer":
            return f"infer from {self.clause}"
        if self.kind == "sense":
            return f"{self.action.name} expecting {'true' if self.value else 'false'} for {self.action.observe}"
        return str(self.action.name)


@dataclass(frozen=True)
class CAction:
    name: str
    precondition: tuple[Lit, ...]
    effects: tuple[CEffect, ...]
    cost: int
    origin: Origin


@dataclass(frozen=True)
class Rule:
    """Derived fluent ``head`` holds when every body literal holds."""

    head: int
    body: tuple[Lit, ...]


@dataclass(frozen=True)
class ClassicalTask:
    name: str
    fluents: tuple[str, ...]
    derived: frozenset[int]
    init: frozenset[int]
    goal: tuple[Lit, ...]
    actions: tuple[CAction, ...]
    axioms: tuple[Rule, ...]

    def action_named(self, name: str) -> CAction:
        return self._by_name()[name]

    def with_init(self, init) -> ClassicalTask:
        """The same task from another initial state, sharing what was derived from the rest.

        Everything kept on the task object (the name map, the SAS+ templates) depends on
        fluents, goal, actions and axioms only, so the new task carries it over and a
        planner writes just its initial-state section.
        """
        t = replace(self, init=frozenset(init))
        for key, value in self.__dict__.items():
            if key.startswith("_"):
                object.__setattr__(t, key, value)
        return t

    def _by_name(self) -> dict[str, CAction]:
        cache = self.__dict__.get("_names")
        if cache is None:
            cache = {a.name: a for a in self.actions}
            object.__setattr__(self, "_names", cache)
        return cache


_BAD = re.compile(r"[^a-z0-9_-]+")


@lru_cache(maxsize=1 << 18)
def _base_name(prefix: str, parts: tuple[str, ...]) -> str:
    """The sanitised name before de-duplication; cached, since every replan names the same atoms again."""
    base = _BAD.sub("_", "_".join((prefix, *parts)).lower()).strip("_") or prefix
    if not base[0].isalpha():
        base = prefix + "_" + base
    return base


class Namer:
    """Deterministic, unique, PDDL-safe lowercase names."""

    def __init__(self) -> None:
        self.used: set[str] = set()

    def __call__(self, prefix: str, *parts: str) -> str:
        base = _base_name(prefix, parts)
        name = base
        k = 1
        while name in self.used:
            k += 1
            name = f"{base}_{k}"
        self.used.add(name)
        return name


class TaskBuilder:
    """Accumulates fluents, actions and rules; used by both translations."""

    def __init__(self, name: str):
        self.name = name
        self.fluent_names: list[str] = []
        self.fluent_index: dict[object, int] = {}
        self.derived: set[int] = set()
        self.actions: list[CAction] = []
        self.rules: list[Rule] = []
        self.names = Namer()
        self.action_names = Namer()

    def fluent(self, key: object, prefix: str, *parts: str, derived: bool = False) -> int:
        idx = self.fluent_index.get(key)
        if idx is None:
            idx = len(self.fluent_names)
            self.fluent_names.append(self.names(prefix, *parts))
            self.fluent_index[key] = idx
            if derived:
                self.derived.add(idx)
        return idx

    def atom_parts(self, atom: Atom) -> tuple[str, ...]:
        return (atom.pred, *atom.args)

    def add_action(self, prefix: str, parts: tuple[str, ...], pre, effects, cost: int, origin: Origin) -> None:
        pre_t = tuple(dict.fromkeys(pre))
        values = {}
        for f, v in pre_t:
            if values.setdefault(f, v) != v:
                return  # contradictory precondition: never applicable
        self.actions.append(CAction(self.action_names(prefix, *parts), pre_t, tuple(dict.fromkeys(effects)), cost, origin))

    def build(self, init: set[int], goal: tuple[Lit, ...]) -> ClassicalTask:
        return ClassicalTask(
            self.name, tuple(self.fluent_names), frozenset(self.derived), frozenset(init), goal,
            tuple(self.actions), tuple(self.rules),
        )
