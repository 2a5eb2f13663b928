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

* "every literal of a clause but one known false" is the conjunction of a *prefix* and a
  *suffix* of the clause's literals (in one global order); prefixes and suffixes are derived
  fluents defined by a chain (each one the shorter one and one more literal), shared by every
  clause that has the same prefix or suffix;
* "some clause lets literal l be inferred" is a derived fluent ``D_l``; the clauses that give
  ``l`` from a single other literal (binary clauses, and a ``oneof``'s "another one is known
  true") are joined by a disjunction chain, shared where the sets of such literals are
  prefixes of each other, which the global order (the literals read most often first) makes
  them on nested clause sets such as the binary search's;
* one inference action per literal: ``D_l`` and ``l`` not yet known, adds ``K l``.

The knowledge each inference step adds is the same as in the direct form: ``K l`` is added
exactly when some clause has all its other literals known false (or, for a ``oneof``, another
of its literals known true). A ``oneof``'s "every other one known false" takes one step per
literal instead of one for all. The size is linear in the clauses' literals plus the chains:
for the binary search, ``O(N^2)`` instead of ``O(N^3)``.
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

    def prefixes(self, kind: str, fluents: Sequence[int]) -> list[int]:
        """``out[k]``: the fluent of the conjunction (``kind`` "and") or disjunction ("or") of
        ``fluents[:k + 1]``, for every ``k`` (one pass: a chain of ``n`` fluents costs ``n`` links)."""
        out: list[int] = []
        for f in fluents:
            out.append(f if not out else self._link(kind, out[-1], f))
        return out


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
    first: dict[int, Clause] = {}
    for clause, guard, lits in usable:
        order = sorted(lits, key=lambda l: (-reads[refuted(l)], refuted(l)))
        false = [refuted(l) for l in order]
        before = chains.prefixes("and", false)  # before[i]: the first i + 1 known false
        after = chains.prefixes("and", false[::-1])[::-1]  # after[i]: those from i on known false
        n = len(order)
        for i, l in enumerate(order):
            target = known(l)
            first.setdefault(target, clause)
            if not guard and n == 2:
                singles.setdefault(target, {})[false[1 - i]] = None
                continue
            body = guard + tuple((f, True) for f in ((before[i - 1] if i else None),
                                                      (after[i + 1] if i + 1 < n else None)) if f is not None)
            bodies.setdefault(target, []).append(body)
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
    for target in sorted(bodies):
        head = b.fluent(("infer", target), "can", str(target), derived=True)
        for body in dict.fromkeys(bodies[target]):
            b.rules.append(Rule(head, body))
        b.add_action("infer", (str(target),), ((head, True), (target, False)),
                     (CEffect((), target, True),), 0, Origin("infer", clause=first[target]))
