"""The K-translation of a belief problem (Bonet & Geffner's K-replanner).

Each fluent ``p`` becomes ``K+p`` (known true) and ``K-p`` (known false):

* preconditions and goals are read as knowledge: ``p`` needs ``K+p``, ``(not p)`` needs ``K-p``;
* an effect ``p`` adds ``K+p`` and deletes ``K-p`` (the reverse for ``(not p)``);
* a conditional effect ``(when C L)`` adds ``K L`` when ``C`` is known (support) and deletes
  ``K not-L`` wherever ``C`` is not known false (cancellation);
* a sensing action observing ``p`` splits into two deterministic outcomes, each needing ``p``
  unknown; one yields ``K+p``, the other ``K-p`` - the planner chooses, reality may disagree;
* each invariant initial clause gives inference actions: all literals but one known false
  makes the last known true; under ``oneof``, one known true makes the others known false.
  Only clauses over atoms no action changes are used: a clause about the initial state
  says nothing about later states once its atoms can change.

The initial state is the agent's current knowledge, so the same function serves every
replanning step.
"""

from __future__ import annotations

from collections.abc import Iterable

from bklva.compile.classical import CEffect, ClassicalTask, Lit, Origin, TaskBuilder
from bklva.compile.formulas import compile_formula
from bklva.pddl.ground import GroundTask
from bklva.pddl.model import Atom


def k_translate(
    task: GroundTask, known_true: Iterable[Atom], known_false: Iterable[Atom], *, name: str = "k"
) -> ClassicalTask:
    """Compile ``task`` from the knowledge state (known-true, known-false atoms) to a classical task."""
    b = TaskBuilder(name)
    # Number K-fluents in fluent order so the output never depends on set iteration order.
    for atom in task.fluents:
        b.fluent((atom, True), "kt", *b.atom_parts(atom))
        b.fluent((atom, False), "kf", *b.atom_parts(atom))

    def k(atom: Atom, value: bool) -> Lit:
        return (b.fluent_index[(atom, value)], True)

    def kf(atom: Atom, value: bool) -> int:
        return b.fluent_index[(atom, value)]

    for act in task.actions:
        pre = compile_formula(b, act.precondition, k, "pre_" + act.schema)
        parts = (act.schema, *act.args)
        if act.observe is not None:
            p = act.observe
            unknown = ((kf(p, True), False), (kf(p, False), False))
            for value in (True, False):
                b.add_action(
                    "s", parts + ("true" if value else "false",),
                    pre + unknown, (CEffect((), kf(p, value), True),), 1, Origin("sense", act, value),
                )
            continue
        effects: list[CEffect] = []
        for e in act.effects:
            lit = e.literal
            known = kf(lit.atom, lit.positive)
            opposite = kf(lit.atom, not lit.positive)
            if not e.condition:
                effects.append(CEffect((), known, True))
                effects.append(CEffect((), opposite, False))
                continue
            support = tuple(k(c.atom, c.positive) for c in e.condition)
            effects.append(CEffect(support, known, True))
            effects.append(CEffect(support, opposite, False))
            cancel = tuple((kf(c.atom, not c.positive), False) for c in e.condition)
            effects.append(CEffect(cancel, opposite, False))
        b.add_action("a", parts, pre, effects, 1, Origin("act", act))

    for ci, clause in enumerate(task.invariant_clauses):
        lits = clause.literals
        for i, li in enumerate(lits):
            others = [lj for j, lj in enumerate(lits) if j != i]
            pre = tuple(k(lj.atom, not lj.positive) for lj in others) + ((kf(li.atom, li.positive), False),)
            b.add_action(
                "infer", (str(ci), str(i), "last"), pre, (CEffect((), kf(li.atom, li.positive), True),), 0,
                Origin("infer", clause=clause),
            )
            if clause.kind == "oneof" and others:
                b.add_action(
                    "infer", (str(ci), str(i), "excl"), (k(li.atom, li.positive),),
                    tuple(CEffect((), kf(lj.atom, not lj.positive), True) for lj in others), 0,
                    Origin("infer", clause=clause),
                )

    init = {b.fluent_index[(a, True)] for a in known_true if (a, True) in b.fluent_index}
    init |= {b.fluent_index[(a, False)] for a in known_false if (a, False) in b.fluent_index}
    goal = compile_formula(b, task.goal, k, "goal")
    return b.build(init, goal)
