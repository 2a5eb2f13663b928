"""The worlds an initial belief allows: enumeration and seeded sampling.

A world assigns every uncertain atom true or false so that every initial
clause holds (``oneof``: exactly one literal true; ``or``: at least one).
Enumeration is a small DPLL search with unit propagation, written here
because it needs the full model set (not one model) with a cap, and because
clause sets are tiny next to what SAT libraries are built for.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from bklva.errors import BeliefError
from bklva.pddl.model import Atom, Clause


class _Clauses:
    def __init__(self, atoms: Sequence[Atom], clauses: Sequence[Clause]):
        self.atoms = list(atoms)
        self.index = {a: i for i, a in enumerate(self.atoms)}
        # Each constraint: (literals as (var, value)), exactly_one flag.
        self.constraints: list[tuple[tuple[tuple[int, bool], ...], bool]] = []
        for c in clauses:
            lits = tuple(sorted({(self.index[l.atom], l.positive) for l in c.literals}))
            self.constraints.append((lits, c.kind == "oneof"))
        self.watch: list[list[int]] = [[] for _ in self.atoms]
        for ci, (lits, _) in enumerate(self.constraints):
            for v, _ in lits:
                self.watch[v].append(ci)

    def propagate(self, assign: list[int | None], trail: list[int], start: int) -> bool:
        """Unit propagation from trail[start:]; False on a conflict."""
        i = start
        while i < len(trail):
            v = trail[i]
            i += 1
            for ci in self.watch[v]:
                lits, exactly_one = self.constraints[ci]
                n_true = 0
                free: list[tuple[int, bool]] = []
                for var, val in lits:
                    a = assign[var]
                    if a is None:
                        free.append((var, val))
                    elif (a == 1) == val:
                        n_true += 1
                if exactly_one and n_true > 1:
                    return False
                if n_true == 0 and not free:
                    return False
                forced: list[tuple[int, bool]] = []
                if n_true == 0 and len(free) == 1:
                    forced.append(free[0])
                elif exactly_one and n_true == 1:
                    forced.extend((var, not val) for var, val in free)
                for var, val in forced:
                    if assign[var] is None:
                        assign[var] = 1 if val else 0
                        trail.append(var)
                    elif (assign[var] == 1) != val:
                        return False
        return True


def enumerate_worlds(atoms: Sequence[Atom], clauses: Sequence[Clause], limit: int) -> list[frozenset[Atom]] | None:
    """All assignments (as sets of true atoms) that satisfy ``clauses``; None if more than ``limit``."""
    cs = _Clauses(atoms, clauses)
    n = len(cs.atoms)
    assign: list[int | None] = [None] * n
    out: list[frozenset[Atom]] = []
    # Initial propagation: clauses with a single literal.
    trail: list[int] = []
    for lits, _ in cs.constraints:
        if len(lits) == 1:
            var, val = lits[0]
            if assign[var] is None:
                assign[var] = 1 if val else 0
                trail.append(var)
            elif (assign[var] == 1) != val:
                return []
    if not cs.propagate(assign, trail, 0):
        return []

    def search(next_var: int) -> bool:
        while next_var < n and assign[next_var] is not None:
            next_var += 1
        if next_var == n:
            out.append(frozenset(cs.atoms[i] for i in range(n) if assign[i] == 1))
            return len(out) <= limit
        for val in (1, 0):
            trail2 = [next_var]
            assign[next_var] = val
            if cs.propagate(assign, trail2, 0):
                if not search(next_var + 1):
                    for v in trail2:
                        assign[v] = None
                    return False
            for v in trail2:
                assign[v] = None
        return True

    if not search(0):
        return None
    return out


def sample_world(atoms: Sequence[Atom], clauses: Sequence[Clause], rng: np.random.Generator) -> frozenset[Atom]:
    """One satisfying assignment by randomised DPLL (not uniform; used where enumeration is too large)."""
    cs = _Clauses(atoms, clauses)
    n = len(cs.atoms)
    order = list(rng.permutation(n))
    for _ in range(1000):
        assign: list[int | None] = [None] * n
        ok = True
        trail: list[int] = []
        for lits, _ in cs.constraints:
            if len(lits) == 1:
                var, val = lits[0]
                assign[var] = 1 if val else 0
                trail.append(var)
        if not cs.propagate(assign, trail, 0):
            break
        for var in order:
            if assign[var] is not None:
                continue
            val = int(rng.integers(2))
            for choice in (val, 1 - val):
                snapshot = list(assign)
                assign[var] = choice
                if cs.propagate(assign, [var], 0):
                    break
                assign = snapshot
            else:
                ok = False
                break
        if ok:
            return frozenset(cs.atoms[i] for i in range(n) if assign[i] == 1)
    raise BeliefError("the initial belief allows no world: its clauses cannot all hold")


def iter_satisfies(world: frozenset[Atom], clauses: Sequence[Clause]) -> Iterator[Clause]:
    """The clauses ``world`` violates."""
    for c in clauses:
        n_true = sum(1 for l in c.literals if (l.atom in world) == l.positive)
        if n_true == 0 or (c.kind == "oneof" and n_true > 1):
            yield c
