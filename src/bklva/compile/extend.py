"""Extending a K-translation to a ground task over more objects (an agent that discovers one).

An agent that discovers an object grounds a task over one more object
(``bklva.pddl.ground.ground(previous=...)``), which holds most of the old task's ground
actions themselves (the same objects). What ``k_translate`` makes of a ground action
depends only on that action and on the atoms it folds, so with the same folded atoms the
old compiled actions are kept as they are. Only the new ground actions (over the new
object, and the quantified ones that gained effects over it) and the goal are K-translated
- by ``k_translate_indexed`` on a task of those actions alone, folding the same atoms -
and their fluents are numbered after the old ones.

The result has the fluents, actions and goal of a fresh translation that folds the same
atoms, numbered and ordered differently: the K-fluents of new atoms come after every old
fluent. Fast Downward's search may then break ties otherwise than on a fresh translation,
so a plan can differ; never what a plan means.
"""

from __future__ import annotations

from bklva.compile.classical import CAction, CEffect, ClassicalTask, Rule
from bklva.compile.ktranslate import k_translate_indexed
from bklva.pddl.ground import GroundTask, add_action_atoms, atoms_of
from bklva.pddl.model import Atom

MIN_REUSED_SHARE = 0.5  # extend only where at least this share of the new task's ground actions is the old task's


def goal_rules(ct: ClassicalTask) -> int:
    """How many rules at the end of ``ct.axioms`` define the goal's derived fluents (the goal is compiled last)."""
    heads = {r.head for r in ct.axioms}
    todo = [f for f, _ in ct.goal if f in heads]
    mine: set[int] = set()
    while todo:
        f = todo.pop()
        if f not in mine:
            mine.add(f)
            todo.extend(g for r in ct.axioms if r.head == f for g, _ in r.body if g in heads)
    n = 0
    for r in reversed(ct.axioms):
        if r.head not in mine:
            break
        n += 1
    return n


def _unique(name: str, used: set[str]) -> str:
    out, k = name, 1
    while out in used:
        k += 1
        out = f"{name}_{k}"
    used.add(out)
    return out


def extend_k_translation(old_task: GroundTask, old_ct: ClassicalTask, old_index: dict[tuple[Atom, bool], int],
                         fold: dict[Atom, bool], task: GroundTask
                         ) -> tuple[ClassicalTask, dict[tuple[Atom, bool], int]] | None:
    """The K-translation ``old_ct`` of ``old_task`` (folding ``fold``) extended to ``task``.

    Returns the task (its initial state empty) and its K-fluent index, or None where it
    cannot be extended: ``task`` changes an atom the old translation folded (no longer a
    constant), either task has initial clauses (their inference actions are not kept
    apart), or fewer than ``MIN_REUSED_SHARE`` of ``task``'s ground actions are the old
    task's own (translating afresh is then as cheap).
    """
    if task.clauses or old_task.clauses or (fold.keys() & task.changed):
        return None
    by_ground: dict[int, list[CAction]] = {id(a): [] for a in old_task.actions}
    for ca in old_ct.actions:
        if ca.origin.action is not None and id(ca.origin.action) in by_ground:
            by_ground[id(ca.origin.action)].append(ca)
    fresh = [a for a in task.actions if id(a) not in by_ground]
    if len(task.actions) - len(fresh) < MIN_REUSED_SHARE * len(task.actions):
        return None

    # The new ground actions and the goal, translated alone over the atoms they read.
    referenced = add_action_atoms(set(atoms_of(task.goal)), fresh)
    sub = GroundTask(task.source, tuple(fresh), tuple(a for a in task.fluents if a in referenced),
                     frozenset(a for a in task.facts if a in referenced), (), (), task.goal)
    sub_fold = {a: v for a, v in fold.items() if a in referenced}
    sub_ct, sub_index, _ = k_translate_indexed(sub, [a for a, v in sub_fold.items() if v],
                                               [a for a, v in sub_fold.items() if not v], name=old_ct.name, fold=sub_fold)

    # Its fluents renumbered after the old ones; K-fluents of old atoms keep their numbers.
    index = dict(old_index)
    names = list(old_ct.fluents)
    used = set(names)
    derived = set(old_ct.derived)
    key_of = {i: key for key, i in sub_index.items()}
    remap: list[int] = []
    for i, name in enumerate(sub_ct.fluents):
        key = key_of.get(i)
        if key is not None and key in index:
            remap.append(index[key])
            continue
        n = len(names)
        names.append(_unique(name, used))
        remap.append(n)
        if key is not None:
            index[key] = n
        if i in sub_ct.derived:
            derived.add(n)

    def lits(ls):
        return tuple((remap[f], v) for f, v in ls)

    compiled: dict[int, list[CAction]] = {}
    for ca in sub_ct.actions:
        compiled.setdefault(id(ca.origin.action), []).append(ca)
    taken = {ca.name for a in task.actions for ca in by_ground.get(id(a), ())}
    actions: list[CAction] = []
    for a in task.actions:
        reused = by_ground.get(id(a))
        if reused is not None:
            actions.extend(reused)
            continue
        for ca in compiled.get(id(a), ()):
            actions.append(CAction(_unique(ca.name, taken), lits(ca.precondition),
                                   tuple(CEffect(lits(e.condition), remap[e.fluent], e.value) for e in ca.effects),
                                   ca.cost, ca.origin))
    n_goal = goal_rules(old_ct)
    rules = old_ct.axioms[:len(old_ct.axioms) - n_goal] + tuple(Rule(remap[r.head], lits(r.body)) for r in sub_ct.axioms)
    ct = ClassicalTask(old_ct.name, tuple(names), frozenset(derived), frozenset(), lits(sub_ct.goal),
                       tuple(actions), rules)
    return ct, index
