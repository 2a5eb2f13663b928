"""Short clauses that every possible world of an exact belief satisfies.

The K-translation infers one initial clause at a time: from a clause whose other literals
are all known false it learns the last one. What follows only from several clauses together
(minesweeper: one count says "exactly one of these two cells", a second count says "two of
these three", so a third cell is safe) is out of its reach, although the exact belief knows
it. Here the belief's worlds are read for the clauses of at most ``max_literals`` literals
that hold in every one of them: its *bounded prime implicates*, each not subsumed by a
shorter one. Handed to the K-translation as clauses that hold from now on
(``k_translate``'s ``implied``), they let a plan draw such combined inferences from what it
will observe.

Only atoms that no action changes are used: a clause over them that holds in every world
of the belief holds in every world of every later belief (actions leave those atoms alone
and observations only remove worlds), so it is an invariant of the rest of the episode.

A factored belief (``bklva.belief.factored``) is read factor by factor. That is complete:
its worlds are the product of its factors' worlds, so a clause holds in all of them exactly
when its literals within one factor already do (else pick, in every factor, a world that
falsifies that factor's literals), and a prime implicate never spans two factors.

Each atom's worlds are one Python integer used as a bit set (bit ``i``: true in world
``i``), so a clause holds when the OR of its literals' sets is full. Written here rather
than taken from a library: the BDD package (``dd``) would need an implicate enumeration
it does not provide, and the bit sets are a few lines. The work is bounded
(``MAX_WORK``, in literal sets ORed times world words) and so is the output
(``max_clauses``); past either, the clauses found so far, shortest first, are returned.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from itertools import combinations

from bklva.pddl.model import Atom, Clause, Literal

# Bound on the search's work: candidate clauses tried times 64-bit words per world set.
MAX_WORK = 20_000_000
MAX_CLAUSES = 5_000


def parts(belief) -> list[Sequence[frozenset[Atom]]]:
    """The belief's world sets to read: its worlds, or its factors' worlds (none for a literal belief)."""
    if belief.worlds is not None:
        return [belief.worlds]
    factors = getattr(belief, "factors", None)
    return [f.worlds for f in factors] if factors is not None else []


def implied_clauses(belief, atoms: Iterable[Atom], *, max_literals: int = 3,
                    max_clauses: int = MAX_CLAUSES, max_work: int = MAX_WORK) -> tuple[Clause, ...]:
    """The clauses of 2 to ``max_literals`` literals over the unknown ``atoms`` that hold in every
    world of ``belief`` and are subsumed by no shorter such clause (shortest first).

    Atoms known in the belief give no clause here: their literals are already known."""
    allowed = frozenset(atoms)
    out: list[Clause] = []
    budget = [max_work]
    for worlds in parts(belief):
        if len(out) >= max_clauses:
            break
        out.extend(_part_clauses(worlds, allowed, max_literals, max_clauses - len(out), budget))
    out.sort(key=lambda c: len(c.literals))
    return tuple(out)


def _literal_sets(worlds: Sequence[frozenset[Atom]], allowed: frozenset[Atom]) -> tuple[list[Literal], list[int], int]:
    """Every literal over the allowed atoms that vary in ``worlds``, with its set of worlds, and the full set."""
    full = (1 << len(worlds)) - 1
    seen: dict[Atom, int] = {}
    for i, w in enumerate(worlds):
        bit = 1 << i
        for a in w:
            if a in allowed:
                seen[a] = seen.get(a, 0) | bit
    varying = [a for a, m in seen.items() if m != full]  # present in some world, so not known false
    varying.sort(key=str)  # the output never depends on set iteration order
    lits, sets = [], []
    for a in varying:
        m = seen[a]
        lits += [Literal(a, True), Literal(a, False)]
        sets += [m, full ^ m]
    return lits, sets, full


def _part_clauses(worlds, allowed, max_literals: int, room: int, budget: list[int]) -> list[Clause]:
    lits, sets, full = _literal_sets(worlds, allowed)
    words = max(1, len(worlds) // 64)
    n = len(lits)
    found: list[Clause] = []
    implied: set[frozenset[int]] = set()  # literal indices of every implicate found
    for size in range(2, max_literals + 1):
        for combo in combinations(range(n), size):
            budget[0] -= words
            if budget[0] < 0 or len(found) >= room:
                return found
            if any(combo[j] // 2 == combo[j + 1] // 2 for j in range(size - 1)):
                continue  # an atom and its negation: a tautology
            acc = 0
            for i in combo:
                acc |= sets[i]
            if acc != full:
                continue
            implied.add(frozenset(combo))  # every implicate, so that longer ones see what subsumes them
            if size > 2 and any(frozenset(sub) in implied for sub in combinations(combo, size - 1)):
                continue  # subsumed by a shorter clause
            found.append(Clause("or", tuple(lits[i] for i in combo)))
    return found
