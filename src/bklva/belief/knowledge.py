"""What a belief knows: known literals read under the K semantics, and the belief that keeps only them.

Every belief (the enumerated ``Belief``, the factored one and ``LiteralBelief``) answers
``value`` and ``knows`` from its ``known_true`` and ``known_false`` alike.
"""

from __future__ import annotations

from dataclasses import dataclass

from bklva.errors import BeliefError
from bklva.pddl.ground import GroundAction, GroundTask, simplify
from bklva.pddl.model import And, Atom, Clause, Formula, Not, Or


def knows_k(f: Formula, known_true: frozenset[Atom], known_false: frozenset[Atom]) -> bool:
    """K semantics of a simplified (NNF) formula over known literals."""
    if isinstance(f, Atom):
        return f in known_true
    if isinstance(f, Not):
        return f.arg in known_false
    if isinstance(f, And):
        return all(knows_k(a, known_true, known_false) for a in f.args)
    if isinstance(f, Or):
        return any(knows_k(a, known_true, known_false) for a in f.args)
    raise TypeError(f"not in negation normal form: {f!r}")


class Knowledge:
    """Reading known literals; every belief has ``known_true`` and ``known_false``."""

    known_true: frozenset[Atom]
    known_false: frozenset[Atom]

    @property
    def world_count(self) -> int:
        """How many worlds the belief holds possible (0 where they are not enumerated). Unlike
        ``len()``, which Python caps at 2**63 - 1, any size: a factored belief's product of its
        parts can pass that."""
        return len(self)

    def value(self, atom: Atom) -> bool | None:
        """True or False when known, None when unknown."""
        if atom in self.known_true:
            return True
        if atom in self.known_false:
            return False
        return None

    def knows(self, formula: Formula) -> bool:
        """Whether ``formula`` is known, read under the K semantics.

        A literal is known when it holds in every possible world; a conjunction when
        every part is known; a disjunction when some part is known. So
        ``(or p (not p))`` means "whether p is known", as in the K-translation's goals.
        """
        return knows_k(simplify(formula), self.known_true, self.known_false)


@dataclass(frozen=True)
class LiteralBelief(Knowledge):
    """Known literals only, for beliefs too large to enumerate.

    Updated as the K-translation models it (support and cancellation for conditional
    effects) and closed under unit propagation of the invariant initial clauses. It is
    sound - what it calls known is true in every possible world - but can know less than
    the exact belief.
    """

    fluents: tuple[Atom, ...]
    known_true: frozenset[Atom]
    known_false: frozenset[Atom]
    clauses: tuple[Clause, ...]
    worlds = None

    @classmethod
    def initial(cls, task: GroundTask) -> "LiteralBelief":
        uncertain = set(task.uncertain)
        kf = frozenset(p for p in task.fluents if p not in task.facts and p not in uncertain)
        return cls(task.fluents, task.facts, kf, task.invariant_clauses)._propagate()

    def progress(self, action: GroundAction) -> "LiteralBelief":
        kt, kf = set(self.known_true), set(self.known_false)
        gained: list[tuple[Atom, bool]] = []
        for e in action.effects:
            cond = e.condition
            p, positive = e.literal.atom, e.literal.positive
            if all(self.value(c.atom) == c.positive for c in cond):
                gained.append((p, positive))
            elif not any(self.value(c.atom) == (not c.positive) for c in cond):
                (kf if positive else kt).discard(p)  # the effect may happen: the opposite is no longer known
        # Deletes first, then adds: when both happen, the add wins, as in the world.
        for p, positive in sorted(gained, key=lambda g: g[1]):
            (kt if positive else kf).add(p)
            (kf if positive else kt).discard(p)
        return LiteralBelief(self.fluents, frozenset(kt), frozenset(kf), self.clauses)._propagate()

    def observe(self, atom: Atom, value: bool) -> "LiteralBelief":
        if self.value(atom) == (not value):
            raise BeliefError(f"observing {atom} = {str(value).lower()} contradicts what the belief knows")
        kt, kf = set(self.known_true), set(self.known_false)
        (kt if value else kf).add(atom)
        return LiteralBelief(self.fluents, frozenset(kt), frozenset(kf), self.clauses)._propagate()

    def _propagate(self) -> "LiteralBelief":
        kt, kf = set(self.known_true), set(self.known_false)
        changed = True
        while changed:
            changed = False
            for c in self.clauses:
                true_lits = [l for l in c.literals if (l.atom in kt if l.positive else l.atom in kf)]
                open_lits = [l for l in c.literals if l.atom not in kt and l.atom not in kf]
                if c.kind == "oneof" and len(true_lits) > 1:
                    raise BeliefError(f"the belief breaks the clause {c}: more than one literal holds")
                if not true_lits and not open_lits:
                    raise BeliefError(f"the belief breaks the clause {c}: no literal can hold")
                forced = []
                if not true_lits and len(open_lits) == 1:
                    forced = [open_lits[0]]
                elif c.kind == "oneof" and true_lits:
                    forced = [l.negate() for l in open_lits]
                for l in forced:
                    (kt if l.positive else kf).add(l.atom)
                    changed = True
        return LiteralBelief(self.fluents, frozenset(kt), frozenset(kf), self.clauses) if (
            len(kt) != len(self.known_true) or len(kf) != len(self.known_false)) else self

    def __len__(self) -> int:
        return 0  # worlds are not enumerated
