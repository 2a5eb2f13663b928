"""The K-translation's inferences from the initial clauses, written compactly for large clause sets.

``bklva.compile.ktranslate`` gives every clause of ``L`` literals ``L`` inference actions
("every other literal known false: this one known true"), each with ``L`` preconditions,
and a ``oneof`` also ``L`` actions with ``L - 1`` effects ("this one known true: every
other known false"). That is ``L^2`` literals per clause: a belief whose clauses are long
and many gets a task that grows as the cube of its size. LW1's binary-search encoding over
``N`` points has ``N`` clauses "test p answered yes: the secret is one of the points below p"
of up to ``N`` literals, ``N^2 / 2`` clauses "the secret below p: test p answers yes" and a
``oneof`` over the ``N`` points: 757k precondition literals at ``N = 128``.

This module writes the same inferences with derived fluents (axioms), so each one is read
once instead of once per inference:

* the clauses' literals are put in one global order (the literals that clauses read most often
  first), so that nested clauses (the secret below p, below p + 1, ...) share their beginnings;
* "every literal of a clause but l known false" is the conjunction of the *prefix* before l
  and the *suffix* after it. Prefixes are chains of derived fluents (each link: the shorter
  one and one more literal), shared by every clause that starts the same way. The suffixes that
  give one literal from the same prefix are joined by a disjunction that is factored by their
  first literal (``(x and a) or (x and b)`` = ``x and (a or b)``), so a family of suffixes that
  start alike takes one rule per literal in all, not one per clause and literal; a suffix no
  other one shares a start with becomes a chain of its own;
* a binary clause gives each of its literals from the other one alone, and a ``oneof`` gives
  "known false" to each literal from a disjunction chain of the others known true; one
  disjunction chain per literal gathers such single fluents, in an order (the ones that give
  the most literals first) that lets nested sets share it;
* one inference action per literal ``l``: "some clause gives l" (a derived fluent) and ``l``
  not yet known, adds ``K l``.

The knowledge each inference step adds is the same as in the direct form: ``K l`` is added
exactly when some clause has all its other literals known false (or, for a ``oneof``, another
of its literals known true); ``tests/test_translation.py`` checks this in every knowledge state
of random clause sets. A ``oneof``'s "every other one known false" takes one step per literal
instead of one for all. The binary search over ``N`` points then takes ``O(N)`` rules and
actions (8,174 rules and 3,580 actions at ``N = 512``) where the direct form takes ``O(N^3)``
literals; reading its ``N^2 / 2`` ground clauses is what is left growing as ``N^2``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence

from bklva.compile.classical import CEffect, Lit, Origin, Rule, TaskBuilder
from bklva.pddl.model import Clause, Literal

# A clause to infer from: the clause, the literals the task needs to read its guard (the
# clause's "holds" fluent, or none), and the literals that are not folded.
Usable = tuple[Clause, tuple[Lit, ...], tuple[Literal, ...]]


def direct_size(usable: Sequence[Usable]) -> int:
    """Precondition and effect literals of the direct form (``ktranslate``'s own) of these inferences."""
    n = 0
    for clause, guard, lits in usable:
        k, g = len(lits), len(guard)
        n += k * (k + g + 1)  # per literal: the others known false, it not yet known, the guard; one effect
        if _is_oneof(clause) and k > 1:
            n += k * (k + g)  # per literal: it known true, the guard; the others known false
    return n


def _is_oneof(clause: Clause) -> bool:
    return clause.kind == "oneof"


class _Chains:
    """Hash-consed derived fluents: each link of a chain is keyed by the link before it and the
    fluent it adds, so chains with a common start are one chain up to where they part."""

    def __init__(self, b: TaskBuilder):
        self.b = b
        self.false: list[list[int]] = []  # per clause, its literals' known-false fluents in order
        self.made: dict[tuple[int, int], int] = {}  # suffix (clause, i) -> its fluent, where made
        self.any: dict[frozenset, int] = {}  # a set of fluents and suffixes -> the fluent of their disjunction

    def _link(self, kind: str, shorter: int, added: int) -> int:
        key = (kind, shorter, added)
        index = self.b.fluent_index
        head = index.get(key)
        if head is None:
            head = self.b.fluent(key, "any" if kind == "or" else "and", str(len(self.b.fluent_names)), derived=True)
            if kind == "or":
                self.b.rules.append(Rule(head, ((shorter, True),)))
                self.b.rules.append(Rule(head, ((added, True),)))
            else:
                self.b.rules.append(Rule(head, ((shorter, True), (added, True))))
        return head

    def suffix(self, node) -> int:
        """The fluent of a clause's suffix conjunction ``node`` (see ``_parts``), made on first need."""
        if isinstance(node, int):
            return node
        todo = []
        while not isinstance(node, int) and node not in self.made:
            todo.append(node)
            node = self._parts(node)[0]
        f = node if isinstance(node, int) else self.made[node]
        for v in reversed(todo):
            f = self.made[v] = self._link("and", f, self._parts(v)[1])
        return f

    def _parts(self, node) -> tuple[object, int]:
        """A suffix ``(clause, i)`` of a clause's literals known false, from the i-th on: the suffix
        after it (a fluent for the last literal alone) and the i-th literal's known-false fluent."""
        c, i = node
        false = self.false[c]
        return ((c, i + 1) if i + 2 < len(false) else false[-1]), false[i]

    def any_of(self, nodes: frozenset) -> int:
        """The fluent of the disjunction of ``nodes`` (fluents, or suffixes ``(clause, i)``), factored:
        the suffixes that start with the same literal share it, ``(x and a) or (x and b)`` =
        ``x and (a or b)``.

        Suffixes are made into fluents only where no other suffix shares their start, so a clause
        family such as the binary search's ("every point from i + 1 to p - 1 not the secret, and
        test p answers yes", for every p > i) takes one rule per point in all instead of one per
        clause and point. Worked from a stack (the sets nest thousands deep).
        """
        memo = self.any
        stack = [nodes]
        while stack:
            s = stack[-1]
            if s in memo:
                stack.pop()
                continue
            plain: list[int] = []
            groups: dict[int, list] = {}
            for n in sorted(s, key=lambda n: (n,) if isinstance(n, int) else n):
                if isinstance(n, int):
                    plain.append(n)
                else:
                    groups.setdefault(self._parts(n)[1], []).append(n)
            shared = {added: frozenset(self._parts(n)[0] for n in ns) for added, ns in groups.items() if len(ns) > 1}
            todo = [g for g in shared.values() if g not in memo]
            if todo:
                stack.extend(todo)
                continue
            stack.pop()
            bodies = [((n, True),) for n in plain]
            for added, ns in groups.items():
                if added in shared:
                    bodies.append(((memo[shared[added]], True), (added, True)))
                else:
                    bodies.append(((self.suffix(ns[0]), True),))
            if len(bodies) == 1 and len(bodies[0]) == 1:
                memo[s] = bodies[0][0][0]
                continue
            head = self.b.fluent(("any", s), "any", str(len(self.b.fluent_names)), derived=True)
            self.b.rules.extend(Rule(head, body) for body in bodies)
            memo[s] = head
        return memo[nodes]

    def prefixes(self, kind: str, fluents: Sequence[int]) -> list[int]:
        """``out[k]``: the fluent of the conjunction (``kind`` "and") or disjunction ("or") of
        ``fluents[:k + 1]``, for every ``k`` (one pass: a chain of ``n`` fluents costs ``n`` links)."""
        out: list[int] = []
        for f in fluents:
            out.append(f if not out else self._link(kind, out[-1], f))
        return out


def _clause_bodies(chains: _Chains, clause: Clause, guard: tuple[Lit, ...], order: Sequence[Literal],
                   false: list[int], known, first: dict, split: dict) -> None:
    """Record, for each literal of a clause (in the global order), what gives it: the guard, the
    prefix before it and the suffix after it known false (``split``: target -> (guard, prefix) -> suffixes)."""
    before = chains.prefixes("and", false)  # before[i]: the first i + 1 known false
    chains.false.append(false)
    c = len(chains.false) - 1  # (c, i): the suffix from i on known false (the last alone: its fluent)
    n = len(order)
    for i, l in enumerate(order):
        target = known(l)
        first.setdefault(target, clause)
        afters = split.setdefault(target, {})
        key = (guard, before[i - 1] if i else None)
        if i + 1 == n:
            afters[key] = None  # every other literal is before l: nothing after it to ask for
        elif afters.get(key, ()) is not None:
            afters.setdefault(key, set()).add((c, i + 1) if i + 2 < n else false[-1])


def compact_inferences(b: TaskBuilder, usable: Sequence[Usable], kf: Callable[[object, bool], int]) -> None:
    """Add to ``b`` the inference actions of ``usable`` in the compact form (see the module docstring).

    ``kf(atom, value)`` is the K-fluent "atom known to have value".
    """
    def known(l: Literal) -> int:
        return kf(l.atom, l.positive)

    def refuted(l: Literal) -> int:
        return kf(l.atom, not l.positive)

    # The global order: literals that clauses read most often first (ties by K-fluent number).
    reads = Counter(refuted(l) for _, _, lits in usable for l in lits)
    chains = _Chains(b)
    singles: dict[int, dict[int, None]] = {}  # K l -> the fluents each of which alone gives it
    bodies: dict[int, list[tuple[Lit, ...]]] = {}  # K l -> other bodies that give it
    # K l -> (guard, the conjunction before l) -> the conjunctions after l (None: nothing after l)
    split: dict[int, dict[tuple, set | None]] = {}
    first: dict[int, Clause] = {}
    for clause, guard, lits in usable:
        order = sorted(lits, key=lambda l: (-reads[refuted(l)], refuted(l)))
        false = [refuted(l) for l in order]
        n = len(order)
        if not guard and n == 2:  # a binary clause: each literal from the other one alone
            for i in (0, 1):
                first.setdefault(known(order[i]), clause)
                singles.setdefault(known(order[i]), {})[false[1 - i]] = None
        else:
            _clause_bodies(chains, clause, guard, order, false, known, first, split)
        if _is_oneof(clause) and n > 1:
            true = [known(l) for l in order]
            some_before = chains.prefixes("or", true)
            some_after = chains.prefixes("or", true[::-1])[::-1]
            for i, l in enumerate(order):
                target = refuted(l)
                first.setdefault(target, clause)
                if not guard and n == 2:
                    singles.setdefault(target, {})[true[1 - i]] = None
                    continue
                # another one known true, before it or after it
                for f in ((some_before[i - 1] if i else None), (some_after[i + 1] if i + 1 < n else None)):
                    if f is not None:
                        bodies.setdefault(target, []).append(guard + ((f, True),))
    # Single-literal bodies: one disjunction chain per target, its literals in the global order of
    # how many targets they give, so that nested sets share their chains.
    gives = Counter(f for fs in singles.values() for f in fs)
    for target, fs in singles.items():
        chain = sorted(fs, key=lambda f: (-gives[f], f))
        bodies.setdefault(target, []).insert(0, ((chains.prefixes("or", chain)[-1], True),))
    for target, by_start in split.items():
        for (guard, start), ends in by_start.items():
            parts = ((start,) if start is not None else ()) + ((chains.any_of(frozenset(ends)),) if ends else ())
            bodies.setdefault(target, []).append(guard + tuple((f, True) for f in parts))
    for target in sorted(bodies):
        head = b.fluent(("infer", target), "can", str(target), derived=True)
        for body in dict.fromkeys(bodies[target]):
            b.rules.append(Rule(head, body))
        b.add_action("infer", (str(target),), ((head, True), (target, False)),
                     (CEffect((), target, True),), 0, Origin("infer", clause=first[target]))
