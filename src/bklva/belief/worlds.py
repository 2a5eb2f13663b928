"""The worlds an initial belief allows: counted, enumerated and projected by a BDD; seeded sampling.

A world assigns every uncertain atom true or false so that every initial
clause holds (``oneof``: exactly one literal true; ``or``: at least one).

``WorldSpace`` compiles the clauses into binary decision diagrams (the ``dd`` package,
with CUDD where its wheel has it), one per *component* (the atoms tied together by
clauses, directly or through others). A BDD counts its models without enumerating them,
so "more than the limit" is answered at once even for millions of worlds, and each
component's worlds are read off it in the order a depth-first search over the atoms
(true before false) would find them, the order the beliefs have always used. The space
of a clause set is built once and kept (``world_space``), so the agent, the check and
the sampler of a problem share it. A SAT solver was measured too (``docs/startup.md``):
it finds the worlds one by one, and a count needs every one of them.

``sample_world`` stays a small randomised search with unit propagation: it draws one
world where there are too many to enumerate, and its draws for a seed are kept as they
were.
"""

from __future__ import annotations

import heapq
import sys
import threading
from collections import OrderedDict, deque
from collections.abc import Iterator, Sequence
from functools import cached_property
from itertools import product
from math import prod

import numpy as np

from bklva.errors import BeliefError
from bklva.pddl.model import Atom, Clause

_SPACES_LOCK = threading.RLock()


def _bdd_module():
    """dd's CUDD binding (its compiled wheel), or dd's pure-Python BDD where that is missing.

    Imported on first use, so that commands without an initial belief do not pay for it.
    dd imports networkx, where installed, only to draw BDDs as graphs (which bklva never
    does); that import costs about a second, so it is kept out while dd loads, unless
    networkx is loaded already. A later ``import networkx`` elsewhere works as usual.
    """
    global _BDD
    if _BDD is None:
        with _SPACES_LOCK:
            blocked = "networkx" not in sys.modules
            if blocked:
                sys.modules["networkx"] = None  # type: ignore[assignment]  # "import networkx" fails
            try:
                try:
                    from dd import cudd as module
                except ImportError:  # pragma: no cover - depends on the platform's wheel
                    from dd import autoref as module
            finally:
                if blocked and sys.modules.get("networkx", 0) is None:
                    del sys.modules["networkx"]
            _BDD = module
    return _BDD


_BDD = None


def components(atoms: Sequence[Atom], clauses: Sequence[Clause]) -> list[tuple[list[Atom], list[Clause]]]:
    """``atoms`` grouped by the clauses that tie them (each group with its clauses), in the order of ``atoms``."""
    parent = {a: a for a in atoms}

    def find(x: Atom) -> Atom:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for c in clauses:
        inside = [l.atom for l in c.literals if l.atom in parent]
        for a in inside[1:]:
            ra, rb = find(a), find(inside[0])
            if ra != rb:
                parent[ra] = rb
    groups: dict[Atom, tuple[list[Atom], list[Clause]]] = {}
    for a in atoms:
        groups.setdefault(find(a), ([], []))[0].append(a)
    for c in clauses:  # each clause to its one group, in one pass
        first = next((l.atom for l in c.literals if l.atom in parent), None)
        if first is not None:
            groups[find(first)][1].append(c)
    return list(groups.values())


def _breadth_first(near: list[set[int]]) -> list[int]:
    """The atoms' positions in breadth-first order over "shares a clause with" (the order used
    where the frontier order would cost too much to compute)."""
    n = len(near)
    seen = [False] * n
    order: list[int] = []
    for s in range(n):
        if seen[s]:
            continue
        seen[s] = True
        queue = deque([s])
        while queue:
            v = queue.popleft()
            order.append(v)
            for w in sorted(near[v]):
                if not seen[w]:
                    seen[w] = True
                    queue.append(w)
    return order


_ORDER_WORK = 4_000_000  # neighbour pairs two steps apart, past which the breadth-first order is used


def _local_order(atoms: Sequence[Atom], clauses: Sequence[Clause]) -> list[int]:
    """The atoms' positions in the order their BDD uses (see ``_variable_order``)."""
    return _variable_order(atoms, clauses)[0]


def _variable_order(atoms: Sequence[Atom], clauses: Sequence[Clause]) -> tuple[list[int], bool]:
    """The atoms' positions in an order that keeps the frontier small: at each step the atom whose
    placing leaves the fewest placed atoms with neighbours still to place ("shares a clause with").

    The BDD distinguishes, at each level, the assignments of the atoms placed so far that still
    matter to the clauses not yet complete, so its width grows with that frontier. An atom
    defined by a few others (a sensed condition's atom and the cells it counts) is then placed
    soon after them, instead of long before them: on LW1's minesweeper 04x04 (97 atoms tied by
    1,833 clauses) the BDD has 50 thousand nodes instead of 138 thousand in breadth-first order,
    built in 2.7 s instead of 25 s on the same loaded machine. Ties go to the atom first reached
    from the placed ones (as a breadth-first order would), which keeps grid-like clause sets (a
    wumpus world's cells and their sensors) local; a new start goes to the atom most others share
    clauses with (a counted cell before the atoms defined by it). A greedy rule (an optimal order
    is NP-hard);
    its heap updates only the atoms two steps from the one placed (where those are too many,
    ``_ORDER_WORK``, the breadth-first order, with the atoms that others define placed after
    their inputs: ``_defined_after_inputs``).

    Also whether the order is one planned from such definitions, which CUDD's reordering
    should then leave alone while the BDD is built (on LW1's search row of 256 points it
    tripled the time, to no gain).
    """
    n = len(atoms)
    index = {a: i for i, a in enumerate(atoms)}
    near: list[set[int]] = [set() for _ in atoms]
    for c in clauses:
        vs = {index[l.atom] for l in c.literals}
        for v in vs:
            near[v].update(vs)
    for v in range(n):
        near[v].discard(v)
    if sum(len(x) ** 2 for x in near) > _ORDER_WORK:
        # one large oneof, say: every atom next to every other
        defined = _or_definitions(atoms, clauses, index)
        return _defined_after_inputs(_breadth_first(near), defined), bool(defined)
    left = [len(near[v]) for v in range(n)]  # neighbours not yet placed
    placed = [False] * n
    # when first next to a placed atom; the unreached after all, the most connected first (an
    # atom that many others read, such as a counted cell, before the atoms defined by it)
    by_degree = sorted(range(n), key=lambda v: (-len(near[v]), v))
    reached = [0] * n
    for k, v in enumerate(by_degree):
        reached[v] = n + k
    clock = 0

    def key(v: int) -> tuple[int, int, int]:
        closed = sum(1 for u in near[v] if placed[u] and left[u] == 1)  # placed ones v completes
        return ((1 if left[v] else 0) - closed, reached[v], v)

    heap = [key(v) for v in range(n)]
    heapq.heapify(heap)
    order: list[int] = []
    while heap:
        k = heapq.heappop(heap)
        v = k[2]
        if placed[v] or k != key(v):
            continue  # a stale entry: v is placed, or its key has changed since (pushed again)
        placed[v] = True
        order.append(v)
        touched = set()
        for u in sorted(near[v]):
            left[u] -= 1
            if reached[u] >= n:
                reached[u] = clock
                clock += 1
            touched.add(u)
            touched.update(near[u])
        for u in touched:
            if not placed[u]:
                heapq.heappush(heap, key(u))
    return order, False


def _or_definitions(atoms: Sequence[Atom], clauses: Sequence[Clause], index: dict[Atom, int]) -> dict[int, list[int]]:
    """Atoms the clauses define as a disjunction of others: position -> its inputs' positions.

    ``x <-> l1 or ... or lm`` is written as the clause ``-x or l1 or ... or lm`` and the binary
    clauses ``x or -li`` (with either sign of x and of each li), as a test's answer defined by
    the points it says yes to. Only used to order the atoms: the clauses are all conjoined as
    they are. Two layers only (no defined atom is an input of another), which keeps the
    definitions acyclic; longer clauses are tried first.
    """
    binary: set[frozenset[tuple[int, bool]]] = set()
    in_binary: dict[tuple[int, bool], int] = {}
    for c in clauses:
        lits = frozenset((index[l.atom], l.positive) for l in c.literals)
        if c.kind != "oneof" and len(lits) == 2:
            binary.add(lits)
            for l in lits:
                in_binary[l] = in_binary.get(l, 0) + 1
    defined: dict[int, list[int]] = {}
    inputs: set[int] = set()
    long = [c for c in clauses if c.kind != "oneof" and len(c.literals) >= 2]
    for c in sorted(long, key=lambda c: -len(c.literals)):
        lits = list(dict.fromkeys((index[l.atom], l.positive) for l in c.literals))
        if len(lits) < 2 or len({v for v, _ in lits}) != len(lits):
            continue  # one literal (twice), or a tautology
        for out in lits:
            x = (out[0], not out[1])  # the clause says x -> the others
            rest = [l for l in lits if l != out]
            if (x[0] in defined or x[0] in inputs or in_binary.get(x, 0) < len(rest)
                    or any(v in defined for v, _ in rest)):
                continue
            if all(frozenset((x, (v, not pos))) in binary for v, pos in rest):
                defined[x[0]] = [v for v, _ in rest]
                inputs.update(defined[x[0]])
                break
    return defined


def _defined_after_inputs(order: list[int], defined: dict[int, list[int]]) -> list[int]:
    """``order`` with each defined atom moved right after the last of its inputs, and the inputs
    that feed more definitions first (stable otherwise): nested definitions (each a disjunction of
    a prefix of the same atoms) then alternate with their inputs, and the BDD stays narrow.
    Without definitions, ``order`` as it is."""
    if not defined:
        return order
    feeds: dict[int, int] = {}
    for xs in defined.values():
        for v in xs:
            feeds[v] = feeds.get(v, 0) + 1
    base = sorted((v for v in order if v not in defined), key=lambda v: -feeds.get(v, 0))
    at = {v: k for k, v in enumerate(base)}
    after: dict[int, list[int]] = {}
    for x in (v for v in order if v in defined):
        after.setdefault(max(at[v] for v in defined[x]), []).append(x)
    out = []
    for k, v in enumerate(base):
        out.append(v)
        out.extend(after.get(k, ()))
    return out


class _Part:
    """One component: its atoms (in the given order), their BDD and its number of models."""

    def __init__(self, bdd, atoms: list[Atom], clauses: list[Clause], offset: int):
        self.atoms = atoms
        self.n_clauses = len(clauses)
        self.names = [f"v{offset + i}" for i in range(len(atoms))]
        order, planned = _variable_order(atoms, clauses)
        bdd.declare(*(self.names[i] for i in order))
        before = bdd.configure(reordering=False) if planned else None
        try:
            self.function = self._conjoin(bdd, atoms, clauses, planned)
        finally:
            if before is not None:
                bdd.configure(reordering=before["reordering"])
        self.bdd = bdd
        self.count = self._fold(count=True)

    def _conjoin(self, bdd, atoms: list[Atom], clauses: list[Clause], planned: bool):
        var = {a: bdd.var(n) for a, n in zip(atoms, self.names)}
        level = {a: bdd.level_of_var(n) for a, n in zip(atoms, self.names)}
        # Conjoin each clause once every atom it reads has been met in the order: the
        # partial BDDs then stay close to the final one. In an order planned from
        # definitions, the clauses whose last atom is the same (a bucket) are conjoined first,
        # pairwise as a balanced tree: the many clauses on one defined atom (a test's answer
        # implied by each point before it) then cost n log n, not n times the BDD so far
        # (4x faster on LW1's search row of 256 points). Elsewhere one by one, as measured
        # faster there (a 10 x 10 wumpus world with 8 hazard pairs: 0.14 s against 0.46 s).
        buckets: dict[int, list] = {}
        for c in clauses:
            top = max((level[l.atom] for l in c.literals), default=-1)
            buckets.setdefault(top, []).append(c)
        u = bdd.true
        for top in sorted(buckets):
            bucket = [_clause_bdd(bdd, c, var, level) for c in buckets[top]]
            if planned:
                u &= _balanced_and(bdd, bucket)
            else:
                for b in bucket:
                    u &= b
        return u

    def masks(self, places: Sequence[int] | None = None) -> list[int]:
        """The worlds as bit masks of true atoms, in depth-first order (true before false).

        ``places``: each atom's bit, decreasing (the first atom the highest bit); by default
        the part's own places, ``len(atoms) - 1`` down to 0.
        """
        n = len(self.atoms)
        places = [1 << (n - 1 - i) for i in range(n)] if places is None else places
        return sorted(self._fold(count=False, places=places), reverse=True)

    def worlds(self) -> list[frozenset[Atom]]:
        return as_sets(self.masks(), self.atoms)

    def _fold(self, count: bool, places: Sequence[int] = ()):
        """The number of models (``count``), or their bit masks, read off the BDD in its level order.

        Levels are read afresh: CUDD may have reordered the variables since the BDD was built.
        Nodes are folded bottom-up, the deepest level first (no recursion: a part may have
        thousands of atoms); the atoms a path skips are free (true or false).
        """
        n = len(self.atoms)
        bdd = self.bdd
        levels = [bdd.level_of_var(name) for name in self.names]
        by_level = sorted(range(n), key=lambda i: levels[i])
        pos = {levels[i]: k for k, i in enumerate(by_level)}
        bits = [places[i] for i in by_level] if not count else []  # the bit of the atom at each position
        false, true = bdd.false, bdd.true

        def children(u):
            return (~u.high, ~u.low) if u.negated else (u.high, u.low)

        nodes: dict[int, object] = {}
        stack = [self.function]
        while stack:
            u = stack.pop()
            if u == false or u == true or int(u) in nodes:
                continue
            nodes[int(u)] = u
            stack.extend(children(u))
        value: dict[int, object] = {}

        def spread(x, k: int, j: int):
            # x, over the atoms from position j on, widened over the free atoms k ... j-1.
            if count:
                return x << (j - k)
            for b in reversed(bits[k:j]):
                x = [m | b for m in x] + x
            return x

        def at(u, k: int):
            # The value of u over the atoms at positions k ... n-1 (u's own value already folded).
            if u == false:
                return 0 if count else []
            if u == true:
                return spread(1 if count else [0], k, n)
            return spread(value[int(u)], k, pos[u.level])

        for key, u in sorted(nodes.items(), key=lambda item: -pos[item[1].level]):
            j = pos[u.level]
            hi, lo = children(u)
            x_hi, x_lo = at(hi, j + 1), at(lo, j + 1)
            value[key] = x_hi + x_lo if count else [m | bits[j] for m in x_hi] + x_lo
        return at(self.function, 0)


def _balanced_and(bdd, us: list):
    """The conjunction of ``us``, pairwise as a balanced tree."""
    if not us:
        return bdd.true
    while len(us) > 1:
        us = [us[i] & us[i + 1] if i + 1 < len(us) else us[i] for i in range(0, len(us), 2)]
    return us[0]


def _clause_bdd(bdd, c: Clause, var: dict[Atom, object], level: dict[Atom, int]):
    # The deepest literal first: each step then adds a node above the others (a long clause
    # costs its length, not its length squared).
    lits = [var[l.atom] if l.positive else ~var[l.atom]
            for l in sorted(dict.fromkeys(c.literals), key=lambda l: -level[l.atom])]
    if c.kind != "oneof":
        u = bdd.false
        for x in lits:
            u |= x
        return u
    none, one = bdd.true, bdd.false  # no literal true so far; exactly one so far
    for x in lits:
        none, one = none & ~x, (one & ~x) | (none & x)
    return one


def _chunks(items: Sequence, make) -> list[tuple[int, int, list]]:
    """Per eight bits of a mask (the first item the highest bit): its shift, its width's mask, and a
    table from those bits' values to ``make`` of the items whose bits are set (twelve bits measured
    slower: larger tables)."""
    n = len(items)
    out = []
    for start in range(0, n, 8):
        width = min(8, n - start)
        names = items[start:start + width]
        table = [make([names[width - 1 - b] for b in range(width) if v >> b & 1][::-1]) for v in range(1 << width)]
        out.append((n - start - width, (1 << width) - 1, table))
    return out


def as_sets(masks: Sequence[int], atoms: Sequence[Atom], base: frozenset[Atom] = frozenset()) -> list[frozenset[Atom]]:
    """Bit masks (the first atom the highest bit) as sets of atoms (with ``base``'s), eight bits at a time.

    Each eight bits' atoms are a set made once; a world is the union of its sets, which
    reuses their atoms' hashes instead of hashing every atom of every world again.
    """
    chunks = _chunks(atoms, frozenset)
    return [base.union(*[table[m >> shift & low] for shift, low, table in chunks]) for m in masks]


def read_masks(masks: Sequence[int], values: Sequence) -> list[tuple]:
    """Per mask, the ``values`` of its set bits (``values[i]`` for the i-th atom; None leaves one out)."""
    chunks = _chunks(values, lambda vs: tuple(v for v in vs if v is not None))
    out = []
    for m in masks:
        t: tuple = ()
        for shift, low, table in chunks:
            t += table[m >> shift & low]
        out.append(t)
    return out


def _new_bdd():
    """A BDD manager with a small start-up cache (CUDD grows it as needed; its default costs 50 ms to set up)."""
    module = _bdd_module()
    try:
        return module.BDD(memory_estimate=_BDD_MEMORY, initial_cache_size=_BDD_CACHE)
    except TypeError:  # dd's pure-Python BDD takes no sizes
        return module.BDD()


_BDD_MEMORY = 1 << 30  # CUDD's limit on its own memory, bytes
_BDD_CACHE = 1 << 12


class WorldSpace:
    """The worlds a clause set allows over ``atoms``, as one BDD per component."""

    def __init__(self, atoms: Sequence[Atom], clauses: Sequence[Clause]):
        self.atoms = tuple(atoms)
        known = set(self.atoms)
        for c in clauses:
            for l in c.literals:
                if l.atom not in known:
                    raise BeliefError(f"the initial clause {c} reads {l.atom}, which is not uncertain")
        self.bdd = _new_bdd()
        self.parts: list[_Part] = []
        for atoms_, clauses_ in components(self.atoms, clauses):
            self.parts.append(_Part(self.bdd, atoms_, clauses_, sum(len(p.atoms) for p in self.parts)))
        self._lock = threading.Lock()
        self._parts_read: dict[int, list[frozenset[Atom]]] = {}
        self._all: tuple[int, ...] | None = None

    @cached_property
    def count(self) -> int:
        """How many worlds (every part's number multiplied)."""
        return prod(p.count for p in self.parts)

    def part_worlds(self, i: int) -> list[frozenset[Atom]]:
        """The worlds of part ``i`` over its atoms, in depth-first order (true before false); kept."""
        with self._lock:
            got = self._parts_read.get(i)
            if got is None:
                got = self._parts_read[i] = self.parts[i].worlds()
            return list(got)

    def worlds(self, limit: int) -> list[frozenset[Atom]] | None:
        """Every world (as the set of its true atoms) in depth-first order; None if more than ``limit``."""
        if self.count > limit:
            return None
        with self._lock:
            masks = self._masks()
        return as_sets(masks, self.atoms)  # not kept: a belief keeps its own states

    def masks(self, limit: int) -> tuple[int, ...] | None:
        """The worlds of ``worlds`` as bit masks over ``atoms`` (the first atom the highest bit)."""
        if self.count > limit:
            return None
        with self._lock:
            return self._masks()

    def _masks(self) -> tuple[int, ...]:
        if self._all is None:
            if self.count == 0:
                self._all = ()
            else:
                index = {a: i for i, a in enumerate(self.atoms)}
                n = len(self.atoms)
                # Each part's masks with its atoms at their places among all atoms: a world's mask
                # is then the sum of its parts' masks, and sorting them gives the depth-first order.
                per_part = [p.masks([1 << (n - 1 - index[a]) for a in p.atoms]) for p in self.parts]
                self._all = tuple(per_part[0] if len(per_part) == 1
                                  else sorted(map(sum, product(*per_part)), reverse=True))
        return self._all


_SPACES: OrderedDict[tuple, WorldSpace] = OrderedDict()
_SPACES_KEPT = 8


def world_space(atoms: Sequence[Atom], clauses: Sequence[Clause]) -> WorldSpace:
    """The ``WorldSpace`` of ``clauses`` over ``atoms``, built once and kept for the last few clause sets."""
    key = (tuple(atoms), tuple(clauses))
    with _SPACES_LOCK:
        space = _SPACES.get(key)
        if space is not None:
            _SPACES.move_to_end(key)
            return space
    space = WorldSpace(atoms, clauses)
    with _SPACES_LOCK:
        _SPACES[key] = space
        while len(_SPACES) > _SPACES_KEPT:
            _SPACES.popitem(last=False)
    return space


def enumerate_worlds(atoms: Sequence[Atom], clauses: Sequence[Clause], limit: int) -> list[frozenset[Atom]] | None:
    """All assignments (as sets of true atoms) that satisfy ``clauses``; None if more than ``limit``.

    In depth-first order over ``atoms``, true before false.
    """
    return world_space(atoms, clauses).worlds(limit)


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
