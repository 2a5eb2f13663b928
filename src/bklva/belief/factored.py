"""The exact belief as a product of small independent parts, for beliefs too large to enumerate.

The initial belief is the set of worlds that satisfy the problem's clauses (counted and
enumerated per component by the BDDs of ``bklva.belief.worlds.WorldSpace``). Clauses that
share no atom constrain their atoms independently, so the worlds are the product of the
worlds of each *component* (the atoms tied together by clauses, directly or through
others): a problem with twenty packages, each in one of two offices, has 2**20 worlds but
twenty components of two. ``FactoredBelief`` keeps one world set per component, a
*factor*, and the known atoms outside every factor, and stays exact under actions and
observations:

* an observation keeps the worlds of its atom's factor that agree with it;
* an action's effect whose condition is known happens, or not, alike in every world; an
  effect whose condition reads an unknown atom ties the atom it sets to the condition's
  factors: those factors (and the atom, where it was known) are first merged into one,
  their product, so that the effect is applied world by world without losing the
  correlation it creates (a package carried by a truck whose place is unknown is now
  where the truck is);
* atoms whose value a factor's worlds agree on leave the factor (a package seen in an
  office); a factor left without atoms is dropped.

This is the idea behind factored belief tracking of the kind LW1 approximates with tags
(an atom's value depends only on the clauses it shares atoms with), here kept exact by
merging where actions couple the parts. A merge that would exceed the limit on worlds
turns the belief into the known-literal one (``LiteralBelief``): sound, but it may know
less. Known literals are read off exactly as from the enumerated belief (the same per
literal); the worlds themselves are not enumerated (``worlds`` is None), so what needs
them (the world-tagged translation, sensing on the way, likelihood costs) is not used.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from itertools import product
from math import prod

from bklva.belief.knowledge import Knowledge, LiteralBelief
# components is read from here by benchmarks and tests.
from bklva.belief.worlds import components, world_space  # noqa: F401
from bklva.errors import BeliefError
from bklva.pddl.ground import GroundAction, GroundTask
from bklva.pddl.model import Atom, Clause


@dataclass(frozen=True)
class Factor:
    """The possible values of ``atoms``: each world is the set of those atoms true in it."""

    atoms: frozenset[Atom]
    worlds: tuple[frozenset[Atom], ...]


class _FallBack(Exception):
    """A merge would exceed the limit on worlds."""


@dataclass(frozen=True)
class FactoredBelief(Knowledge):
    fluents: tuple[Atom, ...]
    fixed: frozenset[Atom]  # the atoms known true that lie in no factor
    factors: tuple[Factor, ...]
    max_worlds: int
    clauses: tuple[Clause, ...]  # the invariant clauses, for the fallback to known literals
    worlds = None  # not enumerated

    @classmethod
    def initial(cls, task: GroundTask, max_worlds: int) -> "FactoredBelief":
        """One factor per component of the initial clauses; BeliefError where one has more than ``max_worlds`` worlds."""
        space = world_space(task.uncertain, task.clauses)  # shared with the enumerated belief
        factors = []
        for i, part in enumerate(space.parts):
            if part.count > max_worlds:
                raise BeliefError(f"a part of the initial belief allows more than {max_worlds} worlds "
                                  f"({len(part.atoms)} atoms tied by {part.n_clauses} clauses)")
            if not part.count:
                raise BeliefError("the initial belief allows no world: its clauses cannot all hold")
            factors.append(Factor(frozenset(part.atoms), tuple(dict.fromkeys(space.part_worlds(i)))))
        return cls(task.fluents, frozenset(task.facts), tuple(factors), max_worlds,
                   task.invariant_clauses)._shrunk()

    # ------------------------------------------------------------------ reading

    @cached_property
    def _factor_of(self) -> dict[Atom, int]:
        return {a: i for i, f in enumerate(self.factors) for a in f.atoms}

    @cached_property
    def known_true(self) -> frozenset[Atom]:
        out = set(self.fixed)
        for f in self.factors:
            out |= frozenset.intersection(*f.worlds)
        return frozenset(out)

    @cached_property
    def known_false(self) -> frozenset[Atom]:
        possible = set(self.fixed)
        for f in self.factors:
            possible |= frozenset.union(*f.worlds)
        return frozenset(p for p in self.fluents if p not in possible)

    @property
    def world_count(self) -> int:
        return prod(len(f.worlds) for f in self.factors)

    def __len__(self) -> int:
        return self.world_count  # OverflowError past 2**63 - 1: use world_count

    # ------------------------------------------------------------------ updates

    def observe(self, atom: Atom, value: bool) -> "FactoredBelief":
        i = self._factor_of.get(atom)
        if i is None:
            if (atom in self.fixed) != value:
                raise BeliefError(f"observing {atom} = {str(value).lower()} contradicts what the belief knows")
            return self
        f = self.factors[i]
        kept = tuple(w for w in f.worlds if (atom in w) == value)
        if not kept:
            raise BeliefError(f"observing {atom} = {str(value).lower()} contradicts every possible world")
        factors = list(self.factors)
        factors[i] = Factor(f.atoms, kept)
        return FactoredBelief(self.fluents, self.fixed, tuple(factors), self.max_worlds, self.clauses)._shrunk()

    def progress(self, action: GroundAction):
        """The belief after ``action`` (its precondition known); a ``LiteralBelief`` where a merge is too large."""
        try:
            return self._progress(action)
        except _FallBack:
            known = LiteralBelief(self.fluents, self.known_true, self.known_false, self.clauses)._propagate()
            return known.progress(action)

    def _progress(self, action: GroundAction) -> "FactoredBelief":
        factor_of = self._factor_of
        # Which factors each effect with an unknown condition ties together (and the known atom it sets).
        parent = list(range(len(self.factors)))

        def find(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        joining: dict[Atom, int] = {}  # known atoms that an uncertain effect pulls into a factor
        for e in action.effects:
            unknown = {factor_of[c.atom] for c in e.condition if c.atom in factor_of
                       and self.value(c.atom) is None}
            if not unknown:
                continue
            if any(self.value(c.atom) == (not c.positive) for c in e.condition):
                continue  # known not to happen
            p = e.literal.atom
            tied = set(unknown) | ({factor_of[p]} if p in factor_of else set())
            first, *rest = sorted(tied)
            for j in rest:
                parent[find(j)] = find(first)
            if p not in factor_of:
                joining[p] = first
        groups: dict[int, list[int]] = {}
        for i in range(len(self.factors)):
            groups.setdefault(find(i), []).append(i)
        fixed = set(self.fixed)
        merged: list[tuple[set[Atom], list[frozenset[Atom]]]] = []
        root_index: dict[int, int] = {}
        for root, members in groups.items():
            size = prod(len(self.factors[i].worlds) for i in members)
            if size > self.max_worlds:
                raise _FallBack
            atoms: set[Atom] = set().union(*(self.factors[i].atoms for i in members))
            worlds = [frozenset().union(*ws) for ws in product(*(self.factors[i].worlds for i in members))]
            root_index[root] = len(merged)
            merged.append((atoms, worlds))
        for p, i in joining.items():
            atoms, worlds = merged[root_index[find(i)]]
            atoms.add(p)
            if p in fixed:
                fixed.discard(p)
                worlds[:] = [w | {p} for w in worlds]
        known = self.known_true
        kfalse = self.known_false

        def holds(lit, w, atoms) -> bool:
            a = lit.atom
            v = (a in w) if a in atoms else (a in known if a not in kfalse else False)
            return v == lit.positive

        # Effects on known atoms outside every factor: their conditions are known.
        adds, dels = set(), set()
        for e in action.effects:
            p = e.literal.atom
            if any(p in atoms for atoms, _ in merged):
                continue
            if all(holds(c, frozenset(), frozenset()) for c in e.condition):
                (adds if e.literal.positive else dels).add(p)
        fixed = (fixed - dels) | adds
        factors = []
        for atoms, worlds in merged:
            fa = frozenset(atoms)
            touching = [e for e in action.effects if e.literal.atom in fa]
            if not touching:
                factors.append(Factor(fa, tuple(worlds)))
                continue
            out = []
            for w in worlds:
                add, rem = set(), set()
                for e in touching:
                    if all(holds(c, w, fa) for c in e.condition):
                        (add if e.literal.positive else rem).add(e.literal.atom)
                out.append(frozenset((w - rem) | add))  # adds win over deletes, as in the world
            factors.append(Factor(fa, tuple(dict.fromkeys(out))))
        return FactoredBelief(self.fluents, frozenset(fixed), tuple(factors), self.max_worlds, self.clauses)._shrunk()

    def _shrunk(self) -> "FactoredBelief":
        """Atoms every world of their factor agrees on leave it; empty factors go."""
        fixed = set(self.fixed)
        factors = []
        changed = False
        for f in self.factors:
            always = frozenset.intersection(*f.worlds)
            never = f.atoms - frozenset.union(*f.worlds)
            if always or never:
                changed = True
                fixed |= always
                atoms = f.atoms - always - never
                if atoms:
                    factors.append(Factor(atoms, tuple(dict.fromkeys(w & atoms for w in f.worlds))))
            else:
                factors.append(f)
        if not changed:
            return self
        return FactoredBelief(self.fluents, frozenset(fixed), tuple(factors), self.max_worlds, self.clauses)
