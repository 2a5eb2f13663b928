"""The one closed loop of bklva: observe -> update belief -> decide -> act, one step at a time.

Every agent of bklva runs this loop: the contingent agent over a PDDL simulator
(``bklva.agent.contingent``), the robot agent over rendered scenes, RISE datasets and
a Spot (``bklva.agent.robot``), and through them the unified-planning engine, the
Gymnasium runner and the RISE authoring run. What differs between them is a *mind*
(``Mind``): how an observation updates the belief, how a plan is made over it, and
what the agent may do on its own (look around, sense on the way, sense together).
The loop itself - the plan in force, the execution monitor, the limits, the step
record - is written once, here.

The loop is step-wise and its state between steps is immutable (``Turn``):
``decide(mind, turn)`` returns the next action to execute (``Act``) or the end of the
episode (``Stop``); ``learn(mind, turn, act, outcome)`` takes what the world answered.
``run`` drives the two against an environment; ``bklva.up.policy`` drives them over
every outcome to expand a plan tree, or one step at a time for a caller who acts in
the world.

The execution monitor: before an action is executed its precondition must be known
in the belief; where it is not, the agent replans (the plan's model knew more than the
belief, as a sampled tagged task may), and gives up after ``MAX_STUCK`` such replans in
a row. A planned sensing action whose outcome the belief already knows is not executed:
the plan goes on where the known outcome is the one it assumed, and is replaced where
it is not.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

from bklva.pddl.ground import GroundAction
from bklva.pddl.model import Atom, Formula

MAX_STUCK = 3  # replans in a row for a planned action whose precondition is not known


@dataclass(frozen=True)
class StepRecord:
    """One executed step, the same record for every agent.

    ``sensed``/``sensed_value``: the atom a sensing action observed and what it returned;
    ``expected``: what the plan assumed. ``free``: an observation made as part of the
    action before it (a domain whose actions sense several things at once), which is not
    an action of its own. The fields after ``replan`` are the robot's perception of the
    step (what was visible, the answers, the objects found, how the belief changed).
    """

    step: int
    action: str  # ground action of the source domain, e.g. "(move p1-1 p1-2)"
    legal: bool = True
    expected: bool | None = None
    sensed: str | None = None
    sensed_value: bool | None = None
    visible: tuple[str, ...] = ()
    answers: tuple[tuple[str, bool | None, str], ...] = ()
    new_objects: tuple[str, ...] = ()
    gained_true: tuple[str, ...] = ()
    gained_false: tuple[str, ...] = ()
    lost: tuple[str, ...] = ()
    contradictions: tuple[str, ...] = ()
    replan: str | None = None
    plan: tuple[str, ...] = ()  # the plan in force when the action was chosen, this action first
    seconds: float = 0.0
    # P(true) after this step of every atom whose evidence the step changed (answers and effects).
    posteriors: tuple[tuple[str, float], ...] = ()
    look_again: bool = False  # a sensing action on an atom the agent had already observed
    # What a model detector did this step: its points and masks, rejected points, failed calls,
    # and each association decision (empty with the simulator's masks).
    perception: dict = field(default_factory=dict)
    free: bool = False

    @property
    def observed(self) -> str | None:
        """The atom a sensing step observed (``sensed``)."""
        return self.sensed

    @property
    def value(self) -> bool | None:
        """What a sensing step observed (``sensed_value``)."""
        return self.sensed_value

    def as_record(self) -> dict:
        """The step as an episode record's fields (``free`` only where it is set)."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "free"}
        if self.free:
            out["free"] = True
        return out


@dataclass(frozen=True)
class PlannerCall:
    translation: str
    status: str
    seconds: float
    plan_length: int | None
    belief_worlds: int  # the belief's possible worlds (0 where they are not enumerated)
    reason: str  # why this call was made


@dataclass(frozen=True)
class Episode:
    """One run of the loop: how it ended, every step and every planner call."""

    success: bool
    reason: str
    steps: tuple[StepRecord, ...]
    calls: tuple[PlannerCall, ...]
    wall_seconds: float
    initial: dict = field(default_factory=dict)  # what the first observation gave (robot agents)
    belief: Any = None  # the final belief

    @property
    def solved(self) -> bool:
        return self.success

    @property
    def executed(self) -> int:
        """Actions executed (observations made as part of another action do not count)."""
        return sum(1 for s in self.steps if not s.free)

    @property
    def sensing_steps(self) -> int:
        return sum(1 for s in self.steps if s.sensed is not None and not s.free)

    @property
    def planner_calls(self) -> int:
        return len(self.calls)

    @property
    def planning_seconds(self) -> float:
        return sum(c.seconds for c in self.calls)

    @property
    def replans(self) -> tuple[str, ...]:
        """Why each plan was made, in order (the first: "initial plan")."""
        return tuple(c.reason for c in self.calls)

    @property
    def looks_again(self) -> int:
        """Actions spent looking again at something already observed."""
        return sum(1 for s in self.steps if s.look_again)


@dataclass(frozen=True)
class Look:
    """An action the agent takes on its own, not from a plan (a look around, an observation on
    the way or made together with another action): executed like a planned sensing action
    whose outcome the agent does not presume."""

    action: GroundAction
    kind: str = "look"
    value: bool | None = None
    executes: bool = True


@dataclass(frozen=True)
class Act:
    """The loop's decision to execute ``origin.action``.

    ``why``: ``plan`` (the plan's next action), ``look`` (a look around), ``extra`` (an
    observation on the way, before the plan's next physical action) or ``free`` (an
    observation made as part of the action before)."""

    origin: Any  # a compiled action's Origin, or a Look
    why: str = "plan"
    plan: tuple[str, ...] = ()  # the plan in force, this action first (for the record)

    @property
    def action(self) -> GroundAction:
        return self.origin.action


@dataclass(frozen=True)
class Stop:
    success: bool
    reason: str


@dataclass(frozen=True)
class Turn:
    """The loop's state between two steps."""

    belief: Any
    plan: tuple | None = None  # the plan in force (origins still to execute), None: replan
    reason: str = "initial plan"  # why the next plan is made
    stuck: int = 0  # replans in a row for an unknown precondition
    executed: int = 0  # actions executed (free observations do not count)
    steps: tuple[StepRecord, ...] = ()
    calls: tuple[PlannerCall, ...] = ()
    queue: tuple = ()  # observations still to make together with the last action, then its _GroupEnd
    resume: Any = None  # the planned action an observation on the way was made before
    explored: frozenset = frozenset()  # what the agent has looked around from (robot agents)
    confidence: float | None = None  # the threshold the plan in force was made at (robot agents)


@dataclass(frozen=True)
class _GroupEnd:
    """Closes a queue of observations made together with the action ``action_name``."""

    action_name: str


@dataclass(frozen=True)
class Absorbed:
    """What ``Mind.absorb`` makes of an outcome: the new belief, the step record, a reason to
    replan, or the end of the episode."""

    belief: Any
    record: StepRecord | None = None
    replan: str | None = None
    stop: Stop | None = None
    shown: Any = None  # what an episode observer is shown with the record (the observation)
    view: Any = None  # what it is shown of the belief (default: the belief itself)


@dataclass(frozen=True)
class Limits:
    max_steps: int = 500
    max_planner_calls: int = 300


class Mind(Protocol):
    """What differs between agents; the loop calls nothing else."""

    def goal_known(self, belief) -> bool: ...

    def knows(self, belief, formula: Formula) -> bool: ...

    def plan(self, turn: Turn) -> tuple[list | None, tuple[PlannerCall, ...], str, Turn]:
        """A plan (origins) from ``turn``'s belief, the planner calls it took, a status for a
        failure, and the turn (with what the plan was made at)."""
        ...

    def when_goal_known(self, turn: Turn) -> tuple[list | None, str, Turn]:
        """With the goal known: something to do first (a look around and why), or (None, why done)."""
        ...

    def when_no_plan(self, turn: Turn, status: str) -> tuple[list | None, str, Turn]:
        """With no plan: something to do instead (a look around and why), or (None, why stuck)."""
        ...

    def known(self, turn: Turn, atom: Atom) -> bool | None:
        """The outcome of a planned sensing action that the belief already knows, or None."""
        ...

    def on_the_way(self, turn: Turn, origin, rest: tuple) -> GroundAction | None: ...

    def after_the_way(self, turn: Turn, observed: GroundAction, value, origin, rest: tuple) -> str | None:
        """After an observation on the way: a reason to replan, or None to go on with ``origin``."""
        ...

    def together(self, belief, action: GroundAction) -> tuple[GroundAction, ...]: ...

    def worth_together(self, belief, action: GroundAction) -> bool: ...

    def after_together(self, turn: Turn, action_name: str) -> str | None: ...

    def execute(self, env, act: Act) -> Any: ...

    def absorb(self, turn: Turn, act: Act, outcome) -> Absorbed: ...


def _show(origin) -> str:
    if origin.kind == "sense":
        return f"{origin.action.name} [expect {'true' if origin.value else 'false'}]"
    return origin.action.name


def _replan(turn: Turn, reason: str) -> Turn:
    return replace(turn, plan=None, reason=reason)


def decide(mind: Mind, turn: Turn, limits: Limits) -> tuple[Turn, Act | Stop]:
    """The next action to execute from ``turn``, or the end of the episode."""
    while True:
        if turn.queue:
            head, rest = turn.queue[0], turn.queue[1:]
            turn = replace(turn, queue=rest)
            if isinstance(head, _GroupEnd):
                if turn.plan and (why := mind.after_together(turn, head.action_name)) is not None:
                    turn = _replan(turn, why)
                continue
            if mind.worth_together(turn.belief, head):
                return turn, Act(Look(head), "free")
            continue
        if mind.goal_known(turn.belief):
            look, why, turn = mind.when_goal_known(turn)
            if look is None:
                return turn, Stop(True, why)
            turn = replace(turn, plan=tuple(look), reason=why)
        if turn.executed >= limits.max_steps:
            return turn, Stop(False, f"step limit ({limits.max_steps}) reached")
        if not turn.plan:
            if len(turn.calls) >= limits.max_planner_calls:
                return turn, Stop(False, f"planner call limit ({limits.max_planner_calls}) reached")
            plan, calls, status, turn = mind.plan(turn)
            turn = replace(turn, calls=turn.calls + tuple(calls))
            if plan is None:
                plan, why, turn = mind.when_no_plan(turn, status)
                if plan is None:
                    return turn, Stop(False, why)
                turn = replace(turn, reason=why)
            plan = tuple(o for o in plan if o.executes)
            if not plan:
                return turn, Stop(False, "stuck: the plan holds no executable action but the goal is not known")
            turn = replace(turn, plan=plan)
        origin, rest = turn.plan[0], turn.plan[1:]
        in_force = tuple(_show(o) for o in turn.plan)
        action = origin.action
        if origin.kind == "sense" and (known := mind.known(turn, action.observe)) is not None:
            # Already known (observed with an earlier action or in an earlier view): not executed.
            turn = replace(turn, plan=rest)
            if known != origin.value:
                turn = _replan(turn, f"{action.observe} became known {str(known).lower()} before it was observed, "
                                     f"plan assumed {str(origin.value).lower()}")
            continue
        if not mind.knows(turn.belief, action.precondition):
            if turn.stuck + 1 > MAX_STUCK:
                return turn, Stop(False, f"stuck: {action.name} is planned but its precondition is not known")
            turn = replace(_replan(turn, f"precondition of {action.name} not known"), stuck=turn.stuck + 1)
            continue
        turn = replace(turn, stuck=0, plan=rest)
        if origin.kind in ("act", "sense") and (extra := mind.on_the_way(turn, origin, rest)) is not None:
            return replace(turn, resume=origin), Act(Look(extra), "extra", in_force)
        return turn, Act(origin, "look" if origin.kind == "look" else "plan", in_force)


def learn(mind: Mind, turn: Turn, act: Act, outcome) -> tuple[Turn, Stop | None, Absorbed]:
    """``turn`` after ``act`` was executed and the world answered ``outcome``."""
    got = mind.absorb(turn, act, outcome)
    steps = turn.steps + ((got.record,) if got.record is not None else ())
    counted = 1 if (got.record is not None and not got.record.free) else 0
    turn = replace(turn, belief=got.belief, steps=steps, executed=turn.executed + counted)
    if got.stop is not None:
        return turn, got.stop, got
    if act.why == "extra":
        origin, turn = turn.resume, replace(turn, resume=None)
        why = got.replan or mind.after_the_way(turn, act.action, got.record.sensed_value, origin, turn.plan or ())
        turn = _replan(turn, why) if why else replace(turn, plan=(origin, *(turn.plan or ())))
        return turn, None, got
    if got.replan is not None:
        turn = _replan(turn, got.replan)
    if act.why in ("plan", "look"):
        group = mind.together(turn.belief, act.action)
        if group is not None:
            turn = replace(turn, queue=(*group, _GroupEnd(act.action.name)))
    return turn, None, got


class EpisodeObserver(Protocol):
    """Sees an episode as it happens (the recorder writes it to disk)."""

    def start(self, initial: dict, obs, belief) -> None: ...

    def step(self, record: StepRecord, obs, belief) -> None: ...

    def end(self, episode: Episode) -> None: ...


def run(mind: Mind, env, first: Turn, limits: Limits, *, observer: EpisodeObserver | None = None,
        initial: dict | None = None, start: float | None = None, stop: Stop | None = None,
        on_step: Callable[[Turn], None] | None = None) -> Episode:
    """Drive ``decide`` and ``learn`` against ``env`` from the ``first`` turn until the episode
    ends (``stop``: it ended before its first step)."""
    start = time.perf_counter() if start is None else start
    turn = first
    while stop is None:
        turn, decision = decide(mind, turn, limits)
        if isinstance(decision, Stop):
            stop = decision
            break
        outcome = mind.execute(env, decision)
        turn, stop, got = learn(mind, turn, decision, outcome)
        if observer is not None and got.record is not None:
            observer.step(got.record, got.shown, turn.belief if got.view is None else got.view)
        if on_step is not None:
            on_step(turn)
    episode = Episode(stop.success, stop.reason, turn.steps, turn.calls, time.perf_counter() - start,
                      initial or {}, turn.belief)
    if observer is not None:
        observer.end(episode)
    return episode
