"""Compile a ground NNF formula to a conjunction of task literals.

Leaves map through ``leaf`` (a K-fluent in the K-translation, a derived
"known" fluent in the tagged one). A disjunction becomes a derived fluent with
one rule per disjunct, so goals and preconditions with ``or``, ``imply`` and
``exists`` need no exponential expansion.
"""

from __future__ import annotations

from collections.abc import Callable

from bklva.compile.classical import Lit, Rule, TaskBuilder
from bklva.pddl.model import FALSE, TRUE, And, Atom, Formula, Not, Or


def compile_formula(builder: TaskBuilder, f: Formula, leaf: Callable[[Atom, bool], Lit], label: str) -> tuple[Lit, ...]:
    if f == TRUE:
        return ()
    if f == FALSE:
        never = builder.fluent(("never",), "never", derived=True)
        return ((never, True),)
    if isinstance(f, Atom):
        return (leaf(f, True),)
    if isinstance(f, Not) and isinstance(f.arg, Atom):
        return (leaf(f.arg, False),)
    if isinstance(f, And):
        out: list[Lit] = []
        for a in f.args:
            out.extend(compile_formula(builder, a, leaf, label))
        return tuple(out)
    if isinstance(f, Or):
        d = builder.fluent(("or", label, f), "or", label, str(len(builder.fluent_names)), derived=True)
        for a in f.args:
            builder.rules.append(Rule(d, compile_formula(builder, a, leaf, label)))
        return ((d, True),)
    raise TypeError(f"formula not in negation normal form: {f!r}")
