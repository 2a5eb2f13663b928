"""Write a compiled classical task directly as a Fast Downward SAS+ file.

Both translations already ground everything, so running Fast Downward's
Python translator at every replanning step would only re-ground what is
ground. Writing the SAS+ task ourselves lets the driver run the search
component alone. Variables are binary (value 1 = true); derived fluents are
axiom variables in layer 0 whose default is false (their rules only use
derived fluents positively, so one layer suffices).
"""

from __future__ import annotations

from collections import defaultdict

from bklva.compile.classical import CAction, ClassicalTask

SAS_VERSION = 3


def _operator_lines(task: ClassicalTask, a: CAction) -> list[str] | None:
    pre = dict(a.precondition)
    by_var: dict[int, list[tuple[tuple[tuple[int, bool], ...], bool]]] = defaultdict(list)
    for e in a.effects:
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
    pre_post: list[str] = []
    for var in sorted(by_var):
        effs = by_var[var]
        adds = [c for c, v in effs if v]
        # PDDL semantics: when an add and a delete of the same fluent both fire, the add wins.
        # Deletes whose condition implies some add's condition can never win; drop them, and
        # list the rest before the adds (the search applies a variable's last firing effect).
        dels = [c for c, v in effs if not v and not any(set(ac) <= set(c) for ac in adds)]
        pv = pre.get(var)
        pre_val = -1 if pv is None else int(pv)
        for cond, value in [(c, False) for c in dels] + [(c, True) for c in adds]:
            conds = " ".join(f"{f} {int(v)}" for f, v in cond)
            pre_post.append(f"{len(cond)} {conds + ' ' if conds else ''}{var} {pre_val} {int(value)}")
    if not pre_post:
        return None  # an operator that changes nothing can be left out
    prevail = [(f, v) for f, v in sorted(pre.items()) if f not in by_var]
    lines = ["begin_operator", a.name, str(len(prevail))]
    lines.extend(f"{f} {int(v)}" for f, v in prevail)
    lines.append(str(len(pre_post)))
    lines.extend(pre_post)
    lines.append(str(a.cost))
    lines.append("end_operator")
    return lines


def write_sas(task: ClassicalTask) -> str:
    out = ["begin_version", str(SAS_VERSION), "end_version", "begin_metric", "1", "end_metric"]
    out.append(str(len(task.fluents)))
    for i, name in enumerate(task.fluents):
        layer = 0 if i in task.derived else -1
        out += ["begin_variable", f"var{i}", str(layer), "2", f"NegatedAtom {name}()", f"Atom {name}()", "end_variable"]
    out.append("0")  # no mutex groups
    out.append("begin_state")
    out.extend("1" if (i in task.init and i not in task.derived) else "0" for i in range(len(task.fluents)))
    out.append("end_state")
    goal = dict(task.goal)
    out += ["begin_goal", str(len(goal))]
    out.extend(f"{f} {int(v)}" for f, v in sorted(goal.items()))
    out.append("end_goal")
    ops = [lines for a in task.actions if (lines := _operator_lines(task, a)) is not None]
    out.append(str(len(ops)))
    for lines in ops:
        out.extend(lines)
    out.append(str(len(task.axioms)))
    for r in task.axioms:
        out += ["begin_rule", str(len(r.body))]
        out.extend(f"{f} {int(v)}" for f, v in r.body)
        out += [f"{r.head} 0 1", "end_rule"]
    return "\n".join(out) + "\n"
