"""Write a compiled classical task directly as a Fast Downward SAS+ file.

Both translations already ground everything, so running Fast Downward's
Python translator at every replanning step would only re-ground what is
ground. Writing the SAS+ task ourselves lets the driver run the search
component alone. Variables are binary (value 1 = true); derived fluents are
axiom variables in layer 0 whose default is false (their rules only use
derived fluents positively, so one layer suffices).

Only the relevant part of the task is written (``relevant=True``, the default):
a fluent is relevant when the goal reads it, or a precondition or effect
condition of an operator with a relevant effect, or the body of a rule with a
relevant head; effects on other fluents are left out, and so are operators
left with none. No plan needs what is left out (an operator that changes only
irrelevant fluents can be removed from any plan without breaking the rest),
so the search answers the same, but it no longer builds its data structures
for the K-fluents of atoms nothing reads (most of a robot scene's spatial
relations): at 16 drawers 811 of 3,752 fluents are relevant. This is the
relevance analysis Fast Downward's own translator does on PDDL input.

The text is split at the initial-state section (``SasTemplate``): replans
that change only the initial state rewrite only that section.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import replace

from bklva.compile.classical import CAction, ClassicalTask

SAS_VERSION = 3


def _operator_lines(task: ClassicalTask, a: CAction, var: dict[int, int] | None = None,
                    rel: frozenset[int] | None = None) -> list[str] | None:
    """The operator's SAS+ lines, fluents renumbered by ``var`` (effects on fluents outside ``rel``,
    by default outside ``var``, dropped)."""
    pre = dict(a.precondition)
    by_var: dict[int, list[tuple[tuple[tuple[int, bool], ...], bool]]] = defaultdict(list)
    keep = var if rel is None else rel
    for e in a.effects:
        if keep is not None and e.fluent not in keep:
            continue  # irrelevant: nothing reads it
        cond = []
        ok = True
        for f, v in e.condition:
            if f in pre:
                if pre[f] != v:
                    ok = False  # the condition can never hold when the operator applies
                    break
                continue
            cond.append((f, v))
        if not ok:
            continue
        cvals = dict(cond)
        if len(cvals) != len(set(cond)):
            continue  # contradictory condition
        if pre.get(e.fluent) == e.value and not cond:
            continue  # no change
        if cvals.get(e.fluent) == e.value:
            continue  # sets a value the condition already requires
        by_var[e.fluent].append((tuple(sorted(set(cond))), e.value))
    num = (lambda f: f) if var is None else var.__getitem__
    pre_post: list[str] = []
    for fl in sorted(by_var, key=num):
        effs = by_var[fl]
        adds = [c for c, v in effs if v]
        # PDDL semantics: when an add and a delete of the same fluent both fire, the add wins.
        # Deletes whose condition implies some add's condition can never win; drop them, and
        # list the rest before the adds (the search applies a variable's last firing effect).
        dels = [c for c, v in effs if not v and not any(set(ac) <= set(c) for ac in adds)]
        pv = pre.get(fl)
        pre_val = -1 if pv is None else int(pv)
        for cond, value in [(c, False) for c in dels] + [(c, True) for c in adds]:
            conds = " ".join(f"{num(f)} {int(v)}" for f, v in cond)
            pre_post.append(f"{len(cond)} {conds + ' ' if conds else ''}{num(fl)} {pre_val} {int(value)}")
    if not pre_post:
        return None  # an operator that changes nothing can be left out
    prevail = [(f, v) for f, v in sorted(pre.items(), key=lambda fv: num(fv[0])) if f not in by_var]
    lines = ["begin_operator", a.name, str(len(prevail))]
    lines.extend(f"{num(f)} {int(v)}" for f, v in prevail)
    lines.append(str(len(pre_post)))
    lines.extend(pre_post)
    lines.append(str(a.cost))
    lines.append("end_operator")
    return lines


def with_actions(task: ClassicalTask, actions: tuple[CAction, ...]) -> ClassicalTask:
    """``task`` with only ``actions`` (some of its own), remembering ``task`` so that the relevance
    analysis of the result reuses the index of who writes what built for ``task`` once."""
    out = replace(task, actions=actions)
    object.__setattr__(out, "_sas_base", task.__dict__.get("_sas_base", task))
    return out


_WRITERS: dict[int, tuple] = {}  # id(actions tuple) -> (actions, axioms, writers, rules), a few recent ones


def _writers(task: ClassicalTask) -> tuple[dict, dict]:
    """fluent -> [(action, effect condition)] and head -> [rule body], kept per actions tuple (a task
    and its ``with_init`` copies share theirs)."""
    key = id(task.actions)
    cached = _WRITERS.pop(key, None)
    if cached is None or cached[0] is not task.actions or cached[1] is not task.axioms:
        writers: dict[int, list[tuple[CAction, tuple]]] = defaultdict(list)
        for a in task.actions:
            for e in a.effects:
                writers[e.fluent].append((a, e.condition))
        rules: dict[int, list[tuple]] = defaultdict(list)
        for r in task.axioms:
            rules[r.head].append(r.body)
        cached = [task.actions, task.axioms, writers, rules, None]
    _WRITERS[key] = cached
    while len(_WRITERS) > 4:
        _WRITERS.pop(next(iter(_WRITERS)))
    return cached[2], cached[3]


def _base_relevant(base: ClassicalTask) -> tuple[int, ...]:
    """The fluents relevant to ``base``, sorted; kept with its index of writers (``_writers``)."""
    _writers(base)
    cached = _WRITERS[id(base.actions)]
    if cached[4] is None:
        cached[4] = tuple(sorted(relevant_fluents(base)))
    return cached[4]


def relevant_fluents(task: ClassicalTask) -> frozenset[int]:
    """The fluents the goal depends on (see the module docstring), by a backward closure from the goal.

    A task made by ``with_actions`` reads the index of its base task, skipping the actions it left out.
    """
    base = task.__dict__.get("_sas_base")
    writers, rules = _writers(task if base is None else base)
    kept = None if base is None else set(map(id, task.actions))
    relevant: set[int] = set()
    used_actions: set[int] = set()
    todo = [f for f, _ in task.goal]
    while todo:
        f = todo.pop()
        if f in relevant:
            continue
        relevant.add(f)
        for a, cond in writers.get(f, ()):
            i = id(a)
            if kept is not None and i not in kept:
                continue
            todo.extend(g for g, _ in cond)
            if i not in used_actions:
                used_actions.add(i)
                todo.extend(g for g, _ in a.precondition)
        for body in rules.get(f, ()):
            todo.extend(g for g, _ in body)
    return frozenset(relevant)


_VAR_MAPS: dict[tuple[int, ...], dict[int, int]] = {}  # relevant fluents -> their numbering, a few recent ones


def _var_map(keep: tuple[int, ...]) -> dict[int, int]:
    """One numbering object per relevant set, so operator lines cached against it can be recognised."""
    var = _VAR_MAPS.pop(keep, None)
    if var is None:
        var = {f: i for i, f in enumerate(keep)}
    _VAR_MAPS[keep] = var
    while len(_VAR_MAPS) > 8:
        _VAR_MAPS.pop(next(iter(_VAR_MAPS)))
    return var


def _cached_operator_lines(task: ClassicalTask, a: CAction, var: dict[int, int] | None,
                           rel: frozenset[int] | None = None) -> list[str] | None:
    """An operator's lines, kept on the (immutable) action for the numbering they were written with
    (and which of its effects were relevant).

    A task that keeps some of another task's actions (the robot agent drops the looks the
    evidence argues against) then writes only the operators it has not written before.
    """
    kept = var if rel is None else rel
    sig = None if kept is None else tuple(e.fluent in kept for e in a.effects)
    cached = a.__dict__.get("_sas_lines")
    if cached is not None and cached[1] == sig:
        if cached[0] is var:
            return cached[3]
        # Another numbering that gives this operator's fluents the same numbers (a discovery
        # numbers its new fluents after the old ones) gives the same lines.
        if var is not None and cached[2] == tuple(var.get(f) for f in _touched(a)):
            object.__setattr__(a, "_sas_lines", (var, sig, cached[2], cached[3]))
            return cached[3]
    lines = _operator_lines(task, a, var, rel)
    nums = None if var is None else tuple(var.get(f) for f in _touched(a))
    object.__setattr__(a, "_sas_lines", (var, sig, nums, lines))
    return lines


def _touched(a: CAction) -> tuple[int, ...]:
    """Every fluent an operator's lines can name, kept on the action."""
    out = a.__dict__.get("_sas_touched")
    if out is None:
        fs = {f for f, _ in a.precondition}
        for e in a.effects:
            fs.add(e.fluent)
            fs.update(f for f, _ in e.condition)
        out = tuple(sorted(fs))
        object.__setattr__(a, "_sas_touched", out)
    return out


class SasTemplate:
    """A task's SAS+ text with the initial-state section left open: ``text(init)`` fills it in."""

    def __init__(self, task: ClassicalTask, relevant: bool = True):
        base = task.__dict__.get("_sas_base") if relevant else None
        rel = relevant_fluents(task) if relevant else None
        if base is not None:
            # Numbered as the fluents relevant to the task it was cut from, which stay the same
            # between replans: the operators' lines written before are then written again as
            # they were. The fluents only that task needs become variables nothing reads or writes.
            keep = _base_relevant(base)
        else:
            keep = tuple(sorted(rel)) if relevant else range(len(task.fluents))
        var = _var_map(keep) if relevant else None
        num = (lambda f: f) if var is None else var.__getitem__
        out = ["begin_version", str(SAS_VERSION), "end_version", "begin_metric", "1", "end_metric"]
        out.append(str(len(keep)))
        for i, f in enumerate(keep):
            layer = 0 if f in task.derived else -1
            out += ["begin_variable", f"var{i}", str(layer), "2", f"NegatedAtom {task.fluents[f]}()",
                    f"Atom {task.fluents[f]}()", "end_variable"]
        out.append("0")  # no mutex groups
        out.append("begin_state")
        self.head = "\n".join(out) + "\n"
        # the basic (non-derived) fluents in variable order; derived ones start false
        self.state_fluents = tuple(-1 if f in task.derived else f for f in keep)
        goal = dict(task.goal)
        out = ["end_state", "begin_goal", str(len(goal))]
        out.extend(f"{num(f)} {int(v)}" for f, v in sorted(goal.items(), key=lambda fv: num(fv[0])))
        out.append("end_goal")
        cut = rel if base is not None else None
        ops = [lines for a in task.actions if (lines := _cached_operator_lines(task, a, var, cut)) is not None]
        out.append(str(len(ops)))
        for lines in ops:
            out.extend(lines)
        rules = [r for r in task.axioms if rel is None or r.head in rel]
        out.append(str(len(rules)))
        for r in rules:
            out += ["begin_rule", str(len(r.body))]
            out.extend(f"{num(f)} {int(v)}" for f, v in r.body)
            out += [f"{num(r.head)} 0 1", "end_rule"]
        self.tail = "\n".join(out) + "\n"

    def text(self, init: frozenset[int]) -> str:
        state = "\n".join("1" if f in init else "0" for f in self.state_fluents)
        return self.head + state + "\n" + self.tail


def sas_template(task: ClassicalTask, relevant: bool = True) -> SasTemplate:
    """The task's template, built once per task object (tasks are immutable) and kept on it."""
    key = "_sas_relevant" if relevant else "_sas_all"
    cached = task.__dict__.get(key)
    if cached is None:
        cached = SasTemplate(task, relevant)
        object.__setattr__(task, key, cached)
    return cached


def write_sas(task: ClassicalTask, *, relevant: bool = True) -> str:
    """The task as a SAS+ file; ``relevant=False`` writes every fluent and operator."""
    return sas_template(task, relevant).text(task.init)
