"""Sensing on the way: is an observation available now worth an action before the plan goes on?

The optimistic planner puts each observation where its assumption is needed, often at the
end of a walk (the wumpus agent walks to the gold and only there smells the last cells).
When an observation that can be made here and now would show, in some of the belief's
possible worlds, that the plan is going to fail, making it now saves the walk to where the
failure would have been found. Over the exact belief's worlds, for the rest of the plan
(``failure_points``) and for each sensing action applicable now (``worth_sensing``):

* in each world the plan is played forward (its actions applied, its sensing outcomes
  compared with the ones it assumes); the world *fails* at the first assumed outcome it
  contradicts, after the plan's physical actions up to there;
* an outcome of the candidate observation is *decisive* when the plan fails in most of
  the worlds with that outcome (``DECISIVE``), more often than over all worlds: seeing it,
  the agent takes the plan as lost and replans at once;
* the candidate's value is the expected number of physical actions it saves: the sum, over
  the worlds of its decisive outcomes, of the physical actions the plan would have spent
  before finding out, divided by the number of worlds (every world weighs the same, as in
  the belief). It is worth sensing when that value exceeds the sensing action's own cost.

Only decisive outcomes count: an outcome that leaves the plan as likely to work as before
would leave the optimistic planner choosing the same plan again, and the action spent on
the observation would buy nothing. Where the belief is not enumerated (literal beliefs),
nothing is sensed on the way.
"""

from __future__ import annotations

from collections.abc import Sequence

from bklva.compile.classical import Origin
from bklva.pddl.ground import GroundAction, applicable, apply
from bklva.pddl.model import Atom

MAX_WORLDS = 512  # worlds played forward at most (an even stride through the belief beyond it)
# An outcome is decisive when the plan fails in at least this share of its worlds (and in a
# larger share than over all worlds). Chosen on the CLG benchmarks' first 10 hidden worlds
# among 1 (every world), 0.9, 0.8, 0.7 and 0.5: 0.7 saved the most actions with no instance
# worse (docs/plan-quality.md).
DECISIVE = 0.7


def failure_points(plan: Sequence[Origin], worlds: Sequence[frozenset[Atom]]) -> list[int | None]:
    """Per world: the physical actions the rest of ``plan`` executes before an assumed outcome
    fails there (None where every assumption holds)."""
    acts = [o for o in plan if o.executes]
    changed = {e.literal.atom for o in acts if o.kind == "act" for e in o.action.effects}
    static = all(o.action.observe not in changed for o in acts if o.kind == "sense")
    out: list[int | None] = []
    for w in worlds:
        state, walked, failed = w, 0, None
        for o in acts:
            if o.kind == "sense":
                if (o.action.observe in state) != o.value:
                    failed = walked
                    break
            elif static:
                walked += 1
            else:
                if not applicable(o.action, state):
                    failed = walked
                    break
                state = apply(o.action, state)
                walked += 1
        out.append(failed)
    return out


def sample(worlds: Sequence[frozenset[Atom]], limit: int = MAX_WORLDS) -> Sequence[frozenset[Atom]]:
    """At most ``limit`` worlds, an even stride through them."""
    if len(worlds) <= limit:
        return worlds
    step = len(worlds) / limit
    return [worlds[int(i * step)] for i in range(limit)]


def worth_sensing(plan: Sequence[Origin], worlds: Sequence[frozenset[Atom]], candidates: Sequence[GroundAction],
                  cost: float, decisive: float | None = None) -> tuple[GroundAction, float] | None:
    """The candidate observation with the largest expected saving above ``cost``, and that saving.

    ``candidates``: sensing actions applicable now whose outcome is unknown. ``plan``: the
    rest of the plan, from the action about to be executed. ``decisive``: the share of an
    outcome's worlds in which the plan must fail for the outcome to count (``DECISIVE``)."""
    decisive = DECISIVE if decisive is None else decisive
    if not candidates or not any(o.kind == "sense" for o in plan):
        return None
    worlds = sample(worlds)
    fails = failure_points(plan, worlds)
    if all(f is None for f in fails):
        return None
    best: tuple[GroundAction, float] | None = None
    n = len(worlds)
    prior = sum(f is not None for f in fails) / n
    for s in candidates:
        saving = 0.0
        for outcome in (True, False):
            group = [f for w, f in zip(worlds, fails) if (s.observe in w) == outcome]
            failing = [f for f in group if f is not None]
            if (group and len(group) < n and len(failing) >= decisive * len(group)
                    and len(failing) > prior * len(group)):
                saving += sum(failing) / n
        if saving > cost and (best is None or saving > best[1]):
            best = (s, saving)
    return best
