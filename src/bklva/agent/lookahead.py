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

Tests chosen by information (``most_informative``): the optimistic plan asks for the
observation whose assumed outcome it needs, as if that outcome were known to come; among
several observations that could settle the same question it takes whichever its search met
first (LW1's binary search tests the points one by one, as many tests as there are points).
Before a planned observation the agent may make another one instead, where that one

* asks the same kind of question: an instance of the same action schema (``test ?p`` at
  another point). Among the instances of the schema it chose the plan's pick is arbitrary,
  the order its search met them in; another schema asks another question, which the plan
  may not need answered (on CLG's localize3, sensing down before the planned sensing right
  split the positions more evenly but cost that run an action);
* *serves the plan*: one of its outcomes settles what the planned observation would show
  (in every world with that outcome, the planned atom has the same value), and
* splits the belief's worlds more evenly: its expected information (the entropy of its
  outcome over the worlds, every world weighing the same) exceeds the planned one's.

The planned observation stays in the plan: where the other one settled it, it is not made
(the loop goes on, or replans where it is settled against the plan's assumption); where it
did not, the choice is made again. On the binary search this halves the points left with
each test: about log2(N) tests instead of N.
"""

from __future__ import annotations

import math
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
# Worlds weighed at most by ``most_informative`` (an even stride beyond it): a count per
# candidate, so more than ``MAX_WORLDS`` stay cheap.
MAX_SPLIT_WORLDS = 4096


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


def entropy(p: float) -> float:
    """The information, in bits, of an outcome that comes true with probability ``p``."""
    return 0.0 if p <= 0.0 or p >= 1.0 else -(p * math.log2(p) + (1 - p) * math.log2(1 - p))


def most_informative(planned: GroundAction, worlds: Sequence[frozenset[Atom]],
                     candidates: Sequence[GroundAction], same_schema: bool = True) -> tuple[GroundAction, float] | None:
    """The observation to make instead of ``planned``, and its expected information in bits;
    None where ``planned`` is the most informative of those that serve it.

    ``candidates``: sensing actions applicable now whose outcome is unknown; only those of
    ``planned``'s schema count (all of them with ``same_schema`` false). One serves
    ``planned`` where, among the worlds of one of its outcomes, the atom ``planned``
    observes always has the same value; of those, the one with the most even split of
    ``worlds`` is chosen where it splits them more evenly than ``planned`` does (ties keep
    ``planned``)."""
    worlds = sample(worlds, MAX_SPLIT_WORLDS)
    n = len(worlds)
    target = planned.observe
    if n < 2 or target is None:
        return None
    marks = [target in w for w in worlds]
    own = entropy(sum(marks) / n)
    best: tuple[GroundAction, float] | None = None
    for c in candidates:
        if c.observe is None or c.observe == target or (same_schema and c.schema != planned.schema):
            continue
        # (outcome of c, value of the planned atom) -> worlds
        table = {(True, True): 0, (True, False): 0, (False, True): 0, (False, False): 0}
        for w, m in zip(worlds, marks):
            table[(c.observe in w, m)] += 1
        yes, no = table[(True, True)] + table[(True, False)], table[(False, True)] + table[(False, False)]
        if not yes or not no:
            continue  # its outcome is known in these worlds: it tells nothing
        settles = any(table[(o, True)] == 0 or table[(o, False)] == 0 for o in (True, False))
        gain = entropy(yes / n)
        if settles and gain > own + 1e-9 and (best is None or gain > best[1] + 1e-9):
            best = (c, gain)
    return best
