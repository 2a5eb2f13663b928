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
  Clauses over atoms no action changes hold at every step. A clause over atoms that actions
  do change is used only when the caller says it still holds now (``holding``: the exact
  belief checks it in every possible world): it then gets a fluent "the clause holds",
  true initially, that its inference actions need and that every action changing one of
  its atoms deletes - so an inference is drawn only while nothing can have broken the
  clause since the knowledge state the task starts from.

The initial state is the agent's current knowledge, so the same function serves every
replanning step. Atoms that no action changes and that are already known are constants
of this knowledge state: they are folded into the formulas and get no K-fluents, so a
ground task can be reused across replans (grounding is the expensive part) while each
translation stays as small as folding at grounding time would make it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import replace

from bklva.compile.classical import CEffect, ClassicalTask, Lit, Origin, TaskBuilder
from bklva.compile.formulas import compile_formula
from bklva.compile.inference import compact_inferences, direct_size
from bklva.pddl.ground import GroundTask, simplify
from bklva.pddl.model import FALSE, TRUE, And, Atom, Clause, Not, Or

# The clauses' inferences are written directly (one action per clause and literal, as the
# K-replanner does) up to this many precondition and effect literals, and compactly with derived
# fluents above (``bklva.compile.inference``): the direct form grows as the square of a clause's
# length. The bundled CLG instances stay far below (at most about 2,300: localize7's oneof of 34
# cells), so their tasks are written as before; LW1's binary search over 32 points needs 14,635.
COMPACT_ABOVE = 10_000


def k_translate(
    task: GroundTask, known_true: Iterable[Atom], known_false: Iterable[Atom], *, name: str = "k",
    fold: Mapping[Atom, bool] | None = None, holding: Iterable[Clause] | None = None, compact: bool | None = None,
    implied: Iterable[Clause] = (),
) -> ClassicalTask:
    """Compile ``task`` from the knowledge state (known-true, known-false atoms) to a classical task.

    ``fold`` names the known unchanging atoms to fold (default: all of them); any other known
    atom gets K-fluents and enters the initial state instead, which is the same knowledge
    (an unchanging atom's K-fluents never change). ``bklva.compile.incremental`` uses this to
    keep one translation while more unchanging atoms become known.

    ``holding``: the initial clauses over changed atoms that hold in the current knowledge
    state (``None``, the default: none are used, and the task has no fluents for them). With
    it, every such clause of ``task`` gets a "holds" fluent, true initially for the clauses
    named; the task's shape does not depend on which ones are named, only its initial state.

    ``implied``: more clauses over atoms no action changes, inferred from like the invariant
    initial clauses; the caller vouches that they hold in every world from now on (the exact
    belief's bounded prime implicates, ``bklva.belief.implied``).
    """
    return k_translate_indexed(task, known_true, known_false, name=name, fold=fold, holding=holding,
                               compact=compact, implied=implied)[0]


def changing_clauses(task: GroundTask) -> tuple[Clause, ...]:
    """The initial clauses over atoms some action changes (the ones ``holding`` can name)."""
    invariant = set(task.invariant_clauses)
    return tuple(c for c in task.clauses if c not in invariant)


def k_translate_indexed(
    task: GroundTask, known_true: Iterable[Atom], known_false: Iterable[Atom], *, name: str = "k",
    fold: Mapping[Atom, bool] | None = None, holding: Iterable[Clause] | None = None, compact: bool | None = None,
    implied: Iterable[Clause] = ()) -> tuple[ClassicalTask, dict[tuple[Atom, bool], int], dict[Atom, bool]]:
    """``k_translate``, also returning the K-fluent of each (atom, value) and the folded atoms.

    With ``holding``, the index also maps ``(clause, "holds")`` to each changing clause's fluent.
    ``compact``: write the clauses' inferences with derived fluents (``bklva.compile.inference``);
    by default where their direct form would have more than ``COMPACT_ABOVE`` literals.
    """
    b = TaskBuilder(name)
    known_true, known_false = frozenset(known_true), frozenset(known_false)
    changed = task.changed
    if fold is None:
        fixed = {a: True for a in known_true if a not in changed}
        fixed.update({a: False for a in known_false if a not in changed})
    else:
        fixed = dict(fold)
        bad = [a for a, v in fixed.items() if a in changed or a not in (known_true if v else known_false)]
        if bad:
            raise ValueError(f"can fold only known unchanging atoms, not {bad[0]}")
    # Number K-fluents in fluent order so the output never depends on set iteration order.
    for atom in task.fluents:
        if atom in fixed:
            continue
        b.fluent((atom, True), "kt", *b.atom_parts(atom))
        b.fluent((atom, False), "kf", *b.atom_parts(atom))

    def fold_formula(f):
        return simplify(_substitute(f, fixed)) if fixed else f

    def k(atom: Atom, value: bool) -> Lit:
        return (b.fluent_index[(atom, value)], True)

    def kf(atom: Atom, value: bool) -> int:
        return b.fluent_index[(atom, value)]

    # Changing clauses that may be used, each with its "holds" fluent; the atoms each one is over.
    tracked = changing_clauses(task) if holding is not None else ()
    holds = {c: b.fluent((c, "holds"), "holds", str(i)) for i, c in enumerate(tracked)}
    breaks: dict[Atom, list[int]] = {}
    for c, f in holds.items():
        for l in c.literals:
            breaks.setdefault(l.atom, []).append(f)

    for act in task.actions:
        folded = fold_formula(act.precondition)
        if folded == FALSE:
            continue  # known never to apply in this knowledge state
        pre = compile_formula(b, folded, k, "pre_" + act.schema)
        parts = (act.schema, *act.args)
        if act.observe is not None:
            p = act.observe
            if p in fixed:
                continue  # nothing left to learn
            unknown = ((kf(p, True), False), (kf(p, False), False))
            for value in (True, False):
                b.add_action(
                    "s", parts + ("true" if value else "false",),
                    pre + unknown, (CEffect((), kf(p, value), True),), 1, Origin("sense", act, value),
                )
            continue
        effects = _effects(act, fixed, k, kf, breaks)
        b.add_action("a", parts, pre, effects, 1, Origin("act", act))

    usable, numbers = _usable(task, holds, fixed, tuple(implied))
    if compact if compact is not None else direct_size(usable) > COMPACT_ABOVE:
        compact_inferences(b, usable, kf)
    else:
        _direct_inferences(b, usable, numbers, k, kf)

    init = {b.fluent_index[(a, True)] for a in known_true if (a, True) in b.fluent_index}
    init |= {b.fluent_index[(a, False)] for a in known_false if (a, False) in b.fluent_index}
    if holding is not None:
        init |= {holds[c] for c in holding if c in holds}
    goal = compile_formula(b, fold_formula(task.goal), k, "goal")
    index = {key: i for key, i in b.fluent_index.items() if isinstance(key, tuple) and len(key) == 2
             and isinstance(key[0], Atom) and isinstance(key[1], bool)}
    index.update({(c, "holds"): f for c, f in holds.items()})
    return b.build(init, goal), index, fixed


def _effects(act, fixed: dict[Atom, bool], k, kf, breaks: dict[Atom, list[int]]) -> list[CEffect]:
    """The K-effects of a real action: support and cancellation for conditional effects, and the
    "holds" fluents of the changing clauses whose atoms it changes deleted."""
    effects: list[CEffect] = []
    for e in act.effects:
        if any(fixed.get(c.atom, c.positive) != c.positive for c in e.condition):
            continue  # a condition known false: the effect never happens
        if e.condition and any(c.atom in fixed for c in e.condition):
            e = replace(e, condition=tuple(c for c in e.condition if c.atom not in fixed))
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
    if breaks:
        broken = dict.fromkeys(f for e in act.effects for f in breaks.get(e.literal.atom, ()))
        effects.extend(CEffect((), f, False) for f in broken)
    return effects


def _usable(task: GroundTask, holds: dict[Clause, int], fixed: dict[Atom, bool], implied: tuple[Clause, ...] = ()):
    """The clauses left to infer from (clause, guard, literals not folded), and their places among all (for the names)."""
    usable, numbers = [], []
    candidates = [(c, ()) for c in task.invariant_clauses] + [(c, ((f, True),)) for c, f in holds.items()]
    moving = [c for c in implied if any(l.atom in task.changed for l in c.literals)]
    if moving:
        raise ValueError(f"an implied clause must be over atoms no action changes, not {moving[0]}")
    candidates += [(c, ()) for c in implied]  # numbered after the others, so their names stay as they were
    for ci, (clause, guard) in enumerate(candidates):
        if any(fixed.get(l.atom) == l.positive for l in clause.literals):
            continue  # satisfied by what is known: nothing to infer from it
        lits = tuple(l for l in clause.literals if l.atom not in fixed)
        if lits:
            usable.append((clause, guard, lits))
            numbers.append(ci)
    return usable, numbers


def _direct_inferences(b: TaskBuilder, usable, numbers, k, kf) -> None:
    """One inference action per clause and literal: every other literal known false makes it known
    true; under ``oneof``, it known true makes every other one known false."""
    for ci, (clause, guard, lits) in zip(numbers, usable):
        for i, li in enumerate(lits):
            others = [lj for j, lj in enumerate(lits) if j != i]
            pre = guard + tuple(k(lj.atom, not lj.positive) for lj in others) + ((kf(li.atom, li.positive), False),)
            b.add_action(
                "infer", (str(ci), str(i), "last"), pre, (CEffect((), kf(li.atom, li.positive), True),), 0,
                Origin("infer", clause=clause),
            )
            if clause.kind == "oneof" and others:
                b.add_action(
                    "infer", (str(ci), str(i), "excl"), guard + (k(li.atom, li.positive),),
                    tuple(CEffect((), kf(lj.atom, not lj.positive), True) for lj in others), 0,
                    Origin("infer", clause=clause),
                )


def _substitute(f, fixed: dict[Atom, bool]):
    """``f`` with every atom of ``fixed`` replaced by its truth value (simplify afterwards)."""
    if isinstance(f, Atom):
        if f in fixed:
            return TRUE if fixed[f] else FALSE
        return f
    if isinstance(f, Not):
        return Not(_substitute(f.arg, fixed))
    if isinstance(f, And):
        return And(tuple(_substitute(a, fixed) for a in f.args))
    if isinstance(f, Or):
        return Or(tuple(_substitute(a, fixed) for a in f.args))
    raise TypeError(f"not a simplified ground formula: {f!r}")
