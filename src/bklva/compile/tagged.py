"""The world-tagged translation: exact belief tracking inside the classical task.

Where the K-translation loses knowledge (conditional effects whose conditions
are unknown, sensing that informs only through the initial clauses, as in
``localize``), this translation keeps it. The belief is a set of possible
current states, one *tag* per state. Every fluent ``p`` gets a copy ``p@t``
per tag, advanced by the action exactly as the world would be if ``t`` were
the truth; ``out_t`` marks a tag ruled out by an observation. Knowledge is
derived: ``K+p`` holds when every tag is out or has ``p@t``. A sensing action
observing ``p`` splits into two outcomes; each needs ``p`` unknown and rules
out the tags that disagree with it. So the planner sees what sensing will
reveal, and a plan that reaches the goal is one branch of a contingent plan.

The task grows with the number of tags; callers pass a bounded sample when
the belief is large (the agent's monitor catches what a sample misses).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from bklva.compile.classical import (
    CEffect,
    ClassicalTask,
    Lit,
    Origin,
    Rule,
    TaskBuilder,
)
from bklva.compile.formulas import compile_formula
from bklva.pddl.ground import GroundTask
from bklva.pddl.model import Atom


def tagged_translate(task: GroundTask, worlds: Sequence[frozenset[Atom]], *, name: str = "tagged") -> ClassicalTask:
    """Compile ``task`` from the belief ``worlds`` (possible current states) to a classical task."""
    return tagged_translate_indexed(task, worlds, name=name)[0]


@dataclass(frozen=True)
class TagIndex:
    """Where a tagged task keeps its tags: enough to write another belief into its initial state.

    ``fluent[(p, t)]`` is ``p@t``; ``out[t]`` marks tag ``t`` ruled out; ``truth`` is the
    always-true fluent; ``constant`` holds the atoms folded as constants, with their value.
    """

    fluent: dict[tuple[Atom, int], int]
    out: tuple[int, ...]
    truth: int
    constant: dict[Atom, bool]

    def init(self, worlds: Sequence[frozenset[Atom]]) -> set[int]:
        """The initial state for ``worlds`` (at most as many as there are tags; the rest ruled out)."""
        init = {self.truth}
        fluent = self.fluent
        for t, w in enumerate(worlds):
            for p in w:
                i = fluent.get((p, t))
                if i is not None:
                    init.add(i)
        init.update(self.out[len(worlds):])
        return init


def tagged_translate_indexed(
    task: GroundTask, worlds: Sequence[frozenset[Atom]], *, name: str = "tagged", tags: int | None = None,
) -> tuple[ClassicalTask, TagIndex]:
    """``tagged_translate`` with ``tags`` tags (default: one per world; extra tags start ruled out)."""
    if not worlds:
        raise ValueError("the belief holds no world")
    n = len(worlds) if tags is None else tags
    if n < len(worlds):
        raise ValueError(f"{len(worlds)} worlds need at least as many tags, not {n}")
    b = TaskBuilder(name)
    tags = range(n)
    changed = task.changed
    # Atoms with one value in every world and no effect on them are constants of this belief.
    varying = [p for p in task.fluents if p in changed or len({p in w for w in worlds}) > 1]
    constant = {p: (p in worlds[0]) for p in task.fluents if p not in set(varying)}
    out = [b.fluent(("out", t), "out", str(t)) for t in tags]
    for p in varying:
        for t in tags:
            b.fluent((p, t), "w", str(t), *b.atom_parts(p))

    def at(p: Atom, t: int, value: bool) -> Lit | None:
        """Literal 'p has value in tag t', or None when it is constantly true (False: never)."""
        if p in constant:
            return None if constant[p] == value else False  # type: ignore[return-value]
        return (b.fluent_index[(p, t)], value)

    truth = b.fluent(("true",), "true")  # a basic fluent that is always true
    never = None

    def known(p: Atom, value: bool) -> Lit:
        nonlocal never
        if p in constant:
            if constant[p] == value:
                return (truth, True)
            if never is None:
                never = b.fluent(("never",), "never", derived=True)
            return (never, True)
        key = ("known", p, value)
        if key in b.fluent_index:
            return (b.fluent_index[key], True)
        head = b.fluent(key, "kt" if value else "kf", *b.atom_parts(p), derived=True)
        body = []
        for t in tags:
            ok = b.fluent(("ok", p, value, t), "ok", "t" if value else "f", str(t), *b.atom_parts(p), derived=True)
            b.rules.append(Rule(ok, ((out[t], True),)))
            b.rules.append(Rule(ok, ((b.fluent_index[(p, t)], value),)))
            body.append((ok, True))
        b.rules.append(Rule(head, tuple(body)))
        return (head, True)

    for act in task.actions:
        pre = compile_formula(b, act.precondition, known, "pre_" + act.schema)
        parts = (act.schema, *act.args)
        if act.observe is not None:
            p = act.observe
            if p in constant:
                continue  # this belief already knows p
            unknown = ((known(p, True)[0], False), (known(p, False)[0], False))
            for value in (True, False):
                effects = tuple(CEffect(((b.fluent_index[(p, t)], not value),), out[t], True) for t in tags)
                b.add_action("s", parts + ("true" if value else "false",), pre + unknown, effects, 1,
                             Origin("sense", act, value))
            continue
        effects: list[CEffect] = []
        for e in act.effects:
            for t in tags:
                cond: list[Lit] = []
                possible = True
                for c in e.condition:
                    lit = at(c.atom, t, c.positive)
                    if lit is False:
                        possible = False
                        break
                    if lit is not None:
                        cond.append(lit)
                if possible:
                    target = at(e.literal.atom, t, e.literal.positive)
                    if target is None or target is False:
                        continue  # p is constant only if no effect touches it; defensive
                    effects.append(CEffect(tuple(cond), target[0], e.literal.positive))
        b.add_action("a", parts, pre, effects, 1, Origin("act", act))

    index = TagIndex({(p, t): b.fluent_index[(p, t)] for p in varying for t in tags}, tuple(out), truth, constant)
    goal = compile_formula(b, task.goal, known, "goal")
    return b.build(index.init(worlds), goal), index
