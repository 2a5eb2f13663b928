"""A K-translation extended to discovered objects is the fresh translation, renumbered."""

import sys
from pathlib import Path

from bklva.compile.extend import extend_k_translation
from bklva.compile.incremental import Translator
from bklva.compile.ktranslate import k_translate_indexed
from bklva.pddl.ground import ground
from bklva.tasks import make_world

sys.path.insert(0, str(Path(__file__).parent))
from test_incremental_ground import _task  # noqa: E402


def _canonical(ct, index):
    """Every action, rule and the goal over (atom, value) keys; a derived fluent by its rules' bodies."""
    key_of = {i: k for k, i in index.items()}
    rules = {}
    for r in ct.axioms:
        rules.setdefault(r.head, []).append(r.body)

    def lit(f, v):
        if f in key_of:
            return (key_of[f], v)
        return (frozenset(frozenset(lit(g, w) for g, w in body) for body in rules.get(f, ())), v)

    def lits(ls):
        return frozenset(lit(f, v) for f, v in ls)

    actions = sorted((str(a.origin), repr(sorted(map(repr, lits(a.precondition)))),
                      repr(sorted(repr((lits(e.condition), lit(e.fluent, e.value))) for e in a.effects)))
                     for a in ct.actions)
    return actions, lits(ct.goal), {key_of[f] for f in ct.init if f in key_of}


def _known(world, g):
    fl = set(g.fluents)
    # what is in each drawer is known (an unchanging atom: folded), the robot's own state too
    return ({a for a in world.atoms if a in fl and a.pred in ("reachable", "handempty", "containerempty")},
            {a for a in fl if a.pred == "draweropen" or (a.pred == "containerempty" and a not in world.atoms)})


def test_an_extended_translation_has_the_fresh_ones_actions_goal_and_state():
    world = make_world("drawer-cleaning", 0, {"drawers": 3, "objects": 3})
    small = ground(_task(world, set(world.types) - {"block3"}))
    big = ground(_task(world), previous=small)
    kt, kf = _known(world, small)
    tr = Translator()
    tr.k(small, kt, kf)
    kt2, kf2 = _known(world, big)
    extended = tr.k(big, kt2, kf2)
    assert tr.stats.k_extensions == 1 and tr.stats.k_translations == 1
    entry = tr._k[id(big)][1]
    fold = dict.fromkeys(entry.fold_true, True) | dict.fromkeys(entry.fold_false, False)
    fresh, index, _ = k_translate_indexed(big, kt2, kf2, fold=fold)
    assert _canonical(extended, entry.index) == _canonical(fresh, index)
    assert len(extended.actions) == len(fresh.actions)
    assert len({a.name for a in extended.actions}) == len(extended.actions)
    # the old actions are kept as they were; the new block's are new
    old_ct = tr._k[id(small)][1].task
    assert set(map(id, old_ct.actions)) & set(map(id, extended.actions))


def test_no_extension_where_the_new_task_changes_a_folded_atom_or_shares_no_actions():
    world = make_world("drawer-cleaning", 0, {"drawers": 2, "objects": 2})
    small = ground(_task(world, set(world.types) - {"block2"}))
    kt, kf = _known(world, small)
    ct, index, fixed = k_translate_indexed(small, kt, kf)
    assert fixed  # what the drawers hold is folded
    big = ground(_task(world), previous=small)
    changing = next(a for a in big.changed if a.args and a.args[0] != "robot")
    assert extend_k_translation(small, ct, index, {**fixed, changing: True}, big) is None
    assert extend_k_translation(small, ct, index, fixed, ground(_task(world))) is None  # grounded afresh
    assert extend_k_translation(small, ct, index, fixed, big) is not None
