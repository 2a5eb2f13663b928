"""The known-world optimum as a plain classical task: no conditional effects, no axioms.

The optimal plan length SPL divides by is the shortest plan with the hidden world made
known that still does the sensing the goal needs (``bklva.evaluation.metrics``). Its
K-translation has conditional effects (support and cancellation) and derived fluents (a
goal such as "every drawer's content known" is a disjunction), which rule out Fast
Downward's strongest admissible heuristics (LM-cut, merge-and-shrink). With the world
known, the same task is simpler:

* every atom but the sensed ones is known at every step, so its K-fluents are just the
  atom itself (``p`` known true iff ``p``); atoms no action changes are constants, and so
  are atoms false in the world that no effect adds (true ones that no effect deletes);
* a sensed atom never changes (no action changes what a cup holds), so all a plan can
  know of it is whether it has been observed: ``K p`` is "observed" where ``p`` is true
  in the world and impossible where it is false (and the reverse for ``K not p``); an
  observation action needs it not yet observed and makes it observed - only the true
  outcome exists, as the optimum requires;
* a conditional effect's condition is then known whenever the action applies, so each
  action splits into one variant per truth assignment to the conditions it does not fix
  (an opened drawer frees the blocks inside it: one variant per set of blocks still
  inside), and a precondition with ``or`` into one action per disjunct;
* the goal's disjunctions are reached by zero-cost actions that apply only after a
  zero-cost "finish" that ends acting, so that a disjunct counts only in the final state.

The result (``known_world_task``) has the same plans as the K-translation's truthful
task, real actions counted the same (finish and goal steps execute nothing), so its
optimum is the same number. ``None`` where the task falls outside these cases (a
condition on a sensed atom, an action that changes a sensed atom, too many conditions
to split).
"""

from __future__ import annotations

from itertools import product

from bklva.compile.classical import CEffect, ClassicalTask, Origin, TaskBuilder
from bklva.pddl.ground import GroundTask, simplify, to_dnf
from bklva.pddl.model import FALSE, TRUE, And, Atom, Formula, Not, Or

MAX_SPLIT = 8  # at most 2**MAX_SPLIT variants of one action
DNF_LIMIT = 64  # disjuncts of one precondition or goal part


def known_world_task(g: GroundTask, world_atoms: frozenset[Atom], sensed: frozenset[Atom]) -> ClassicalTask | None:
    """The known-world task of ``g`` (module docstring): ``world_atoms`` true, ``sensed`` to be observed."""
    changed = g.changed
    if sensed & changed:
        return None
    # An atom false in the world that no effect adds stays false (a block never goes into a
    # drawer it is not in); one true that no effect deletes stays true.
    adds = {e.literal.atom for a in g.actions for e in a.effects if e.literal.positive}
    dels = {e.literal.atom for a in g.actions for e in a.effects if not e.literal.positive}
    changed = frozenset(p for p in changed if (p in dels if p in world_atoms else p in adds))
    b = TaskBuilder("known")
    observed = Atom("observed", ())  # marker predicate of the leaves that stand for "observed"

    def leaf(p: Atom, positive: bool) -> Formula:
        if p in sensed:
            if (p in world_atoms) != positive:
                return FALSE  # the false outcome is never known
            return Atom(observed.pred, (p.pred, *p.args))
        if p not in changed:
            return TRUE if (p in world_atoms) == positive else FALSE
        return p if positive else Not(p)

    def lift(f: Formula) -> Formula:
        if isinstance(f, Atom):
            return leaf(f, True)
        if isinstance(f, Not):
            return leaf(f.arg, False)
        if isinstance(f, And):
            return And(tuple(lift(a) for a in f.args))
        if isinstance(f, Or):
            return Or(tuple(lift(a) for a in f.args))
        raise TypeError(f"not a simplified ground formula: {f!r}")

    def fluent(a: Atom) -> int:
        return b.fluent(a, "kw", a.pred, *a.args)

    def lits(term) -> tuple:
        return tuple((fluent(l.atom), l.positive) for l in term)

    acting = b.fluent(("acting",), "acting")
    for act in g.actions:
        pre = to_dnf(simplify(lift(act.precondition)), DNF_LIMIT)
        if pre is None:
            return None
        if act.observe is not None:
            p = act.observe
            if p not in sensed:
                continue  # a look at a fact the world already tells: nothing to learn
            seen = fluent(Atom(observed.pred, (p.pred, *p.args)))
            for i, term in enumerate(pre):
                b.add_action("s", (act.schema, *act.args, str(i)), lits(term) + ((seen, False), (acting, True)),
                             (CEffect((), seen, True),), 1, Origin("sense", act, p in world_atoms))
            continue
        effects = []
        for e in act.effects:
            cond = simplify(And(tuple(leaf(c.atom, c.positive) for c in e.condition)))
            if cond == FALSE:
                continue
            terms = to_dnf(cond, 1)
            if terms is None or len(terms) != 1 or any(l.atom.pred == observed.pred for l in terms[0]):
                return None  # a condition on what is sensed: not in this compilation
            effects.append((terms[0], e.literal))
        for i, term in enumerate(pre):
            fixed = {l.atom: l.positive for l in term}
            open_atoms = sorted({l.atom for c, _ in effects for l in c if l.atom not in fixed})
            if len(open_atoms) > MAX_SPLIT:
                return None
            for values in product((True, False), repeat=len(open_atoms)):
                state = dict(fixed)
                state.update(zip(open_atoms, values))
                fire = [lit for c, lit in effects if all(state.get(l.atom) == l.positive for l in c)]
                if not fire:
                    continue
                split = tuple((fluent(a), v) for a, v in zip(open_atoms, values))
                b.add_action("a", (act.schema, *act.args, str(i), *("t" if v else "f" for v in values)),
                             lits(term) + split + ((acting, True),),
                             tuple(CEffect((), fluent(l.atom), l.positive) for l in fire), 1, Origin("act", act))

    # The goal: its literal parts directly, each disjunction through zero-cost steps after "finish".
    goal = simplify(lift(g.goal))
    if goal == FALSE:
        return None
    parts = goal.args if isinstance(goal, And) else (goal,) if goal != TRUE else ()
    target = []
    finish = False
    for n, part in enumerate(parts):
        terms = to_dnf(part, DNF_LIMIT)
        if terms is None:
            return None
        if len(terms) == 1:
            target.extend(lits(terms[0]))
            continue
        finish = True
        reached = b.fluent(("goal", n), "goal", str(n))
        for j, term in enumerate(terms):
            b.add_action("g", (str(n), str(j)), lits(term) + ((acting, False),), (CEffect((), reached, True),), 0,
                         Origin("infer"))
        target.append((reached, True))
    if finish:
        b.add_action("finish", (), ((acting, True),), (CEffect((), acting, False),), 0, Origin("infer"))
    init = {acting} | {i for key, i in b.fluent_index.items() if isinstance(key, Atom) and key in world_atoms}
    return b.build(init, tuple(dict.fromkeys(target)))
