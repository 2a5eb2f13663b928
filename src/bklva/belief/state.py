"""The agent's belief: the set of worlds still possible, and what it knows for sure.

The belief is exact: it holds every current state consistent with the initial
belief, the actions executed and the observations received. Known-true atoms
are those true in every world, known-false those false in every world, the
rest unknown. An observation only removes worlds, so a known value never
reverts to unknown by observation; only an action's modelled effect can make
a fact uncertain again (a conditional effect whose condition is unknown).

Where the worlds are too many to enumerate, ``FactoredBelief`` (``bklva.belief.factored``)
keeps them exactly as a product of independent parts when each part is small enough, and
``LiteralBelief`` (``bklva.belief.knowledge``) keeps known literals only; ``initial_belief``
picks among the three, once per task (the worlds are counted before any is enumerated).
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass
from functools import cached_property

from bklva.belief.factored import FactoredBelief
# knows_k is read from here by bklva.belief.robot.
from bklva.belief.knowledge import Knowledge, LiteralBelief, knows_k  # noqa: F401
from bklva.belief.worlds import as_sets, read_masks, world_space
from bklva.errors import BeliefError
from bklva.pddl.ground import GroundAction, GroundTask, apply
from bklva.pddl.model import Atom, Clause

DEFAULT_MAX_WORLDS = 100_000


def _in_order(atoms: tuple[Atom, ...], masks: tuple[int, ...], facts: frozenset[Atom]) -> tuple[frozenset[Atom], ...]:
    """The states (each world's true ``atoms``, from its bit mask, with ``facts``) sorted as their sorted atoms.

    The order the belief has always had, computed without comparing atoms world by world.
    Two states share ``facts``, so the first atom one has and the other lacks (the smallest
    in the order of atoms) decides: where some fact comes after it, the state that has it is
    first (that is its mask's bit: depth-first order, true first); where none does, their
    atoms from there on compare as sorted lists, here as tuples of ranks.
    """
    rank = {a: i for i, a in enumerate(sorted(set(facts).union(atoms)))}
    top = max((rank[a] for a in facts), default=-1)
    n = len(atoms)
    low = sum(1 << (n - 1 - i) for i, a in enumerate(atoms) if a not in facts and rank[a] < top)
    if any(rank[a] > rank[b] for a, b in zip(atoms, atoms[1:])):  # not as ``ground`` lists them: compare lists
        known = tuple(sorted(rank[a] for a in facts))
        ranks = read_masks(masks, [None if a in facts else rank[a] for a in atoms])
        low, high = 0, [sorted(known + r) for r in ranks]
    else:  # masks compare as ranks
        high = read_masks(masks, [rank[a] if a not in facts and rank[a] > top else None for a in atoms])
    order = sorted(range(len(masks)), key=lambda i: (-(masks[i] & low), high[i]))
    states = as_sets([masks[i] for i in order], atoms, facts)
    return tuple(dict.fromkeys(states)) if facts.intersection(atoms) else tuple(states)


@dataclass(frozen=True)
class Belief(Knowledge):
    fluents: tuple[Atom, ...]
    worlds: tuple[frozenset[Atom], ...]

    @classmethod
    def initial(cls, task: GroundTask, max_worlds: int = DEFAULT_MAX_WORLDS) -> "Belief":
        """Every world the initial belief of ``task`` allows (counted first: none is enumerated past the limit)."""
        space = world_space(task.uncertain, task.clauses)
        masks = space.masks(max_worlds)
        if masks is None:
            raise BeliefError(
                f"the initial belief allows more than {max_worlds} worlds; raise the limit (--max-worlds) to track it exactly"
            )
        if not masks:
            raise BeliefError("the initial belief allows no world: its clauses cannot all hold")
        return cls(task.fluents, _in_order(space.atoms, masks, task.facts))

    @cached_property
    def known_true(self) -> frozenset[Atom]:
        return frozenset.intersection(*self.worlds)

    @cached_property
    def known_false(self) -> frozenset[Atom]:
        possible = frozenset.union(*self.worlds)
        return frozenset(p for p in self.fluents if p not in possible)

    def holding(self, clauses) -> tuple[Clause, ...]:
        """The ``clauses`` that hold in every possible world (``oneof``: exactly one literal true)."""
        def holds(c: Clause, w: frozenset[Atom]) -> bool:
            n = sum(1 for l in c.literals if (l.atom in w) == l.positive)
            return n == 1 if c.kind == "oneof" else n >= 1

        return tuple(c for c in clauses if all(holds(c, w) for w in self.worlds))

    def progress(self, action: GroundAction) -> "Belief":
        """The belief after executing ``action`` (assumed applicable in every world)."""
        return Belief(self.fluents, tuple(dict.fromkeys(apply(action, w) for w in self.worlds)))

    def observe(self, atom: Atom, value: bool) -> "Belief":
        """Keep the worlds that agree with the observation.

        Policy for a contradiction: an observation that no possible world explains means the
        model or the sensor is wrong; the belief refuses it with an error rather than guessing.
        """
        kept = tuple(w for w in self.worlds if (atom in w) == value)
        if not kept:
            raise BeliefError(f"observing {atom} = {str(value).lower()} contradicts every possible world")
        return Belief(self.fluents, kept)

    def __len__(self) -> int:
        return len(self.worlds)


def initial_belief(task: GroundTask, max_worlds: int = DEFAULT_MAX_WORLDS):
    """The exact belief when at most ``max_worlds`` worlds are possible; else the exact
    factored one (``bklva.belief.factored``) when each independent part of it has at most
    that many; else the literal one.

    Kept per task and limit while the task lives: the agent and the independent check of
    a run start from the same belief, and the worlds are counted and enumerated once.
    """
    with _KEPT_LOCK:
        entry = _KEPT.get(id(task))
        if entry is not None and entry[0]() is task and max_worlds in entry[1]:
            return entry[1][max_worlds]
    belief = _initial_belief(task, max_worlds)
    with _KEPT_LOCK:
        entry = _KEPT.get(id(task))
        if entry is None or entry[0]() is not task:
            key = id(task)

            def forget(ref, key=key):
                with _KEPT_LOCK:
                    if key in _KEPT and _KEPT[key][0] is ref:
                        del _KEPT[key]

            entry = _KEPT[key] = (weakref.ref(task, forget), {})
        entry[1][max_worlds] = belief
    return belief


_KEPT: dict[int, tuple[weakref.ref, dict[int, Knowledge]]] = {}
_KEPT_LOCK = threading.Lock()


def _initial_belief(task: GroundTask, max_worlds: int):
    try:
        return Belief.initial(task, max_worlds)
    except BeliefError as exc:
        if "more than" not in exc.message:
            raise
    try:
        return FactoredBelief.initial(task, max_worlds)
    except BeliefError as exc:
        if "more than" not in exc.message:
            raise
    return LiteralBelief.initial(task)
