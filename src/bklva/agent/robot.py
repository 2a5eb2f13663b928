"""The paper's Algorithm 1: observe, update the belief, plan, execute - for the robot tasks.

The belief (``bklva.belief.robot``) holds the objects believed to exist and a
log-odds value per atom; the planner sees an atom as known only when its posterior
passes the confidence threshold. At every replanning step the belief becomes a
contingent problem over the objects known *then* (so a lifted goal covers objects
found mid-run), goes through the K-translation and Fast Downward, and the agent
executes the plan's first actions until something differs from what the plan
assumed: a sensing result, a new object, an expected effect not seen, an unknown
precondition, or a look that left its atom still uncertain.

Looking again is the planner's choice, not a retry loop: an atom whose evidence is
not yet strong enough stays unknown, so the K-translation plans a sensing action for
it again when the goal or a precondition needs it. For such an atom, the plan may
assume only the outcome the evidence leans to (planning for the most likely outcome),
and visual facts - read off the cameras every step - can be looked at anew by the
domain's Observe* actions only where some evidence exists: an atom never seen is not
worth a look, and an exact perceiver never needs one.

Objects are evidence too: an object a model detector found exists with a probability
(``bklva.belief.objects.ExistenceModel``); until that passes the confidence threshold it
is *tentative* - left out of the task the planner sees, so no plan acts on it and the
lifted goal does not cover it. Where the goal is known over the objects known to exist, or
no plan exists, the agent first looks at the position of each tentative object
(``POSITION_LOOK``, at most ``POSITION_LOOKS`` times each, ``POSITION_LOOKS_IN_ALL`` in an
episode): the views it brings confirm the object or fade it until it is dropped as a phantom.
With such a detector a goal over every object of a kind (a universal quantifier) holds only
over the objects found: before ending, the agent looks once at the position of each known
place things stand on, and at a new object of that kind even when the last step founded it.

The loop is bklva's one loop (``bklva.agent.core``); ``RobotAgent`` is the mind it runs
for the robot tasks: detection, association, the evidence belief, looks around and
doubt levels.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace

from bklva.agent import core
from bklva.agent.core import Absorbed, Act, Episode, EpisodeObserver, Limits, Look, PlannerCall, StepRecord, Stop, Turn
from bklva.belief.association import confirm_names, note_perception, referents
from bklva.belief.evidence import (
    DEFAULT_ASSUMED_WRONG_MODEL,
    DEFAULT_ASSUMED_STICKY_MODEL,
    DEFAULT_CONFIDENCE,
    check_assumed_sticky,
    check_assumed_wrong,
    check_confidence,
    probability,
    threshold,
)
from bklva.belief.objects import DEFAULT_EXISTENCE, ExistenceModel
from bklva.belief.robot import (
    ASSOCIATION_RADIUS,
    LOCATION,
    BeliefObject,
    Knowing,
    RobotBelief,
    associate,
    progress,
    rename,
    take_self_state,
    tentative_at,
    update_beliefs,
)
from bklva.compile.classical import ClassicalTask
from bklva.compile.incremental import Translator
from bklva.observation import Environment, Observation, views_of
from bklva.errors import ModelError
from bklva.limits import check_fields
from bklva.pddl.ground import GroundAction, GroundTask, atoms_of, ground
from bklva.pddl.model import TRUE, Atom, ContingentTask, Exists, Forall, Formula, Problem, subformulas
from bklva.perception.base import Perceiver
from bklva.planners.fast_downward import FastDownward
from bklva.planners.sas import with_actions
from bklva.tasks.library import property_atoms
from bklva.tasks.predicates import POSITION_LOOK, PREDICATES, kind_of, planning_domain
from bklva.tasks.world import ROBOT

__all__ = ["ASSOCIATION_RADIUS", "LOCATION", "BeliefObject", "Episode", "EpisodeObserver", "RobotAgent",
           "RobotAgentConfig", "RobotBelief", "RobotEpisode", "StepRecord", "DEFAULT_MAX_STEPS"]

RobotEpisode = Episode  # the robot agent's episodes are the one loop's

DEFAULT_MAX_STEPS = 200  # ten times the longest default-size optimum, room for many replans
POSITION_LOOKS = 2  # looks at a tentative object's position before the agent goes on without it
POSITION_LOOKS_IN_ALL = 12  # and in all, in one episode (a pointer that keeps pointing where nothing is)


@dataclass(frozen=True)
class RobotAgentConfig:
    max_steps: int = DEFAULT_MAX_STEPS
    max_planner_calls: int = 400
    confidence: float = DEFAULT_CONFIDENCE  # P an atom needs to count as known (either way)
    # The error rate the agent assumes for answers that carry no probability of their own;
    # None: the perceiver's own default (the oracle's true noise rate), else 0.1.
    assume_wrong: float | None = None
    # Where no plan exists, how many times to doubt the least certain knowledge before giving up.
    doubt_levels: int = 3
    # How detections weigh as evidence that an object exists; None: what the detector states
    # (its ``existence``), else ``DEFAULT_EXISTENCE``. Objects of the simulator's masks are certain.
    existence: ExistenceModel | None = None
    # The fraction of wrong answers assumed to repeat on the same image (fusion per view,
    # ``bklva.belief.evidence``); None: the perceiver's own default, else 1 (a model repeats itself).
    assume_sticky: float | None = None

    def __post_init__(self) -> None:
        check_fields(self, {name: name for name in ("max_steps", "max_planner_calls", "doubt_levels")})
        check_confidence(self.confidence)
        if self.assume_wrong is not None:
            check_assumed_wrong(self.assume_wrong)
        if self.assume_sticky is not None:
            check_assumed_sticky(self.assume_sticky)


@dataclass(frozen=True)
class Perceived:
    """One observation folded into the belief."""

    belief: RobotBelief
    answers: tuple
    new: tuple[str, ...]
    contradictions: tuple[str, ...]
    visible: tuple[str, ...]
    changed: tuple[Atom, ...]
    perception: dict = field(default_factory=dict)


class RobotAgent:
    """Runs one episode; the environment is reached only through ``reset`` and ``step``."""

    def __init__(self, goal: Formula, perceiver: Perceiver, planner: FastDownward | None = None,
                 config: RobotAgentConfig | None = None):
        self.domain = planning_domain()
        self.goal = goal
        self.perceiver = perceiver
        self.planner = planner or FastDownward()
        self.config = config or RobotAgentConfig()
        q = self.config.assume_wrong
        if q is None:
            q = getattr(perceiver, "default_assumed_wrong", DEFAULT_ASSUMED_WRONG_MODEL)
        self.assumed_wrong = check_assumed_wrong(q)
        s = self.config.assume_sticky
        self.assumed_sticky = check_assumed_sticky(
            getattr(perceiver, "default_assumed_sticky", DEFAULT_ASSUMED_STICKY_MODEL) if s is None else s)
        self.confidence = self.config.confidence  # the policy: P an atom needs to count as known
        stated = getattr(getattr(perceiver, "detector", None), "existence", None)
        self.existence = self.config.existence or (stated if isinstance(stated, ExistenceModel) else DEFAULT_EXISTENCE)
        # Ask only about visual predicates that some precondition or the goal reads.
        self.relevant = _predicates_read(self.domain, goal)
        self._grounded: tuple[tuple, GroundTask] | None = None  # (object set, its ground task)
        self.translator = Translator()  # reuses the translated task between replans (cleared per run)
        self._fluents_of: tuple | None = None  # (ground task, its fluents, those known false unless true)

    # -- belief ---------------------------------------------------------------------

    def _task(self, belief: RobotBelief) -> ContingentTask:
        """The belief's objects as a contingent task in which every visual and sensed atom is open.

        Only the object set (and the properties its types give) shapes the task; what is known
        enters at translation time as the initial state. So one grounding serves every replan
        until an object is discovered.
        """
        types = belief.types
        facts = frozenset(a for a in belief.facts
                          if kind_of(a.pred) == "property" and all(x in types for x in a.args))
        unknown = set()
        for pred, info in PREDICATES.items():
            if info.kind in ("visual", "sensed"):
                unknown.update(Atom(pred, combo) for combo in _combos(self.domain.predicates[pred], types, self.domain))
        problem = Problem("belief", self.domain.name, types, facts, frozenset(unknown), (), self.goal)
        return ContingentTask(self.domain, problem, {**self.domain.constants, **types})

    def _ground(self, belief: RobotBelief) -> GroundTask:
        key = tuple(sorted(belief.types.items()))
        if self._grounded is None or self._grounded[0] != key:
            # a discovery extends the object set: the old objects' ground actions are reused
            previous = self._grounded[1] if self._grounded is not None else None
            self._grounded = (key, ground(self._task(belief), previous=previous))
        return self._grounded[1]

    def goal_atoms(self, belief: RobotBelief) -> frozenset[Atom]:
        """The ground atoms the goal reads over the belief's objects."""
        return frozenset(atoms_of(self._ground(belief).goal))

    def goal_known(self, belief: RobotBelief) -> bool:
        if self.nothing_confirmed(belief):
            return False  # a goal over no object known to exist, while some were seen: not known
        return belief.at(self.confidence).knows(self._ground(belief).goal)

    @staticmethod
    def nothing_confirmed(belief: RobotBelief) -> bool:
        """Whether objects were seen but none is known to exist (a detector that only makes phantoms)."""
        return bool(belief.tentative) and len(belief.types) <= 1

    def unseen_goal_types(self, belief: RobotBelief) -> tuple[str, ...]:
        """The types the goal quantifies over of which the belief holds no object.

        A task that speaks of "the sealed boxes in the cabinet" presupposes some; a goal over
        none of them holds vacuously, which is no reason to stop before having looked."""
        have = set(belief.types.values())
        out = []
        for node in subformulas(self.goal):
            if isinstance(node, (Forall, Exists)):
                for _, t in node.params:
                    if t not in out and not any(self.domain.is_subtype(h, t) for h in have):
                        out.append(t)
        return tuple(out)

    def unfound_goal_objects(self, belief: RobotBelief) -> tuple[str, ...]:
        """The objects the goal names (``box1``) that the belief does not hold yet."""
        named = {a for n in subformulas(self.goal) if isinstance(n, Atom) for a in n.args
                 if not a.startswith("?") and a != ROBOT and a not in self.domain.constants}
        return tuple(sorted(n for n in named if n not in belief.types))

    def _look_around(self, belief: RobotBelief, explored: frozenset[str],
                     missing: tuple[str, ...], *, places_only: bool = False) -> tuple[list | None, frozenset[str]]:
        """Where something is ``missing``, a one-look plan that turns the body camera to a known object
        not yet looked around from (``explored``, returned with it added); None when nothing is
        missing or all were. ``places_only``: only to immovables (where other things stand)."""
        if not missing:
            return None, explored
        for a in self._ground(belief).actions:
            if a.schema != "observenotblocked" or a.args[-1] in explored:
                continue
            if not places_only:
                return [Look(a)], explored | {a.args[-1]}
            if not self.domain.is_subtype(belief.types.get(a.args[-1], ""), "movable"):
                # At its position (legal where nothing is, should the place be a phantom).
                return [Look(GroundAction(POSITION_LOOK, (ROBOT, a.args[-1]), TRUE, (), None))], explored | {a.args[-1]}
        return None, explored

    def quantified_types(self) -> tuple[str, ...]:
        """The types the goal speaks of every object of (its universal quantifiers)."""
        out: list[str] = []
        for node in subformulas(self.goal):
            if isinstance(node, Forall):
                out += [t for _, t in node.params if t not in out]
        return tuple(out)

    def may_miss_objects(self) -> bool:
        """Whether the agent's objects come from a detector stated to err (its own names, existence
        not certain): then a goal over every object of a kind holds only over those found."""
        return bool(getattr(self.perceiver, "own_names", False)) and not self.existence.certain

    def _position_look(self, turn: Turn, fresh: tuple[str, ...] = ()) -> tuple[list | None, str]:
        """A one-look plan at the position of the tentative object most likely to exist that has looks
        left (``POSITION_LOOKS``), and why; (None, "") when there is none.

        An object the last step founded (not the first view's) is not looked at yet: a look founds
        phantoms of its own (a pointer that points where nothing is does so in every view), and
        looking at each in turn would never end), unless it is of a type in ``fresh``: one the goal
        speaks of every object of, whose missing one would make the goal hold falsely."""
        belief = turn.belief
        if sum(1 for s in turn.steps if s.action.startswith(f"({POSITION_LOOK} ")) >= POSITION_LOOKS_IN_ALL:
            return None, ""
        left = [o for o in belief.objects if o.name in belief.tentative and o.position is not None
                and o.looked_at < POSITION_LOOKS and (o.discovered_at < len(turn.steps) or not turn.steps
                                                      or any(self.domain.is_subtype(o.type, t) for t in fresh))]
        if not left:
            return None, ""
        o = max(left, key=lambda o: (o.existence, -o.looked_at, o.name))
        action = GroundAction(POSITION_LOOK, (ROBOT, o.name), TRUE, (), None)
        return [Look(action)], (f"looking at where {o.name} may be: not yet known to exist "
                                f"(P={probability(o.existence):.3f}, {self.config.confidence:g} needed)")

    def unconfirmed(self, belief: RobotBelief) -> str:
        """The tentative objects, for a reason: "" when there are none."""
        names = [f"{o.name} (P={probability(o.existence):.2f})" for o in belief.objects if o.name in belief.tentative]
        return ", ".join(names)

    def update(self, belief: RobotBelief, obs: Observation, step: int, resolve=None) -> Perceived:
        """Fold an observation into the belief: detect, associate, ask, fuse, apply the place rules.

        With a detector that proposes no names (a model's), association is by position and the
        agent names new objects itself; it then declares its names to the environment
        (``resolve``, the environment's ``NamingEnvironment.resolve``), which returns the robot's
        self-knowledge over them.
        """
        found = self.perceiver.detect(obs)
        perception: dict = {}
        notes: tuple[str, ...] = ()
        if getattr(self.perceiver, "own_names", False):
            named = getattr(self, "named_objects", None) or {}
            last = getattr(self.perceiver, "last_detection", {}) or {}
            assoc = associate(belief.objects, found, step, belief=belief.at(self.confidence), cameras=obs.cameras,
                              named=named, existence=self.existence, pointed=tuple(last.get("rejected", ())))
            assoc, renames = confirm_names(assoc, belief.tentative, named)
            if renames:
                belief = replace(belief, facts=frozenset(rename(a, renames) for a in belief.facts),
                                 log_odds={rename(a, renames): l for a, l in belief.log_odds.items()},
                                 tentative=frozenset(renames.get(n, n) for n in belief.tentative))
            declared = referents(assoc.objects, belief.facts, belief.at(self.confidence).known_true)
            observed = resolve(declared) if resolve is not None else frozenset()
            if assoc.dropped:
                gone = set(assoc.dropped)
                belief = replace(belief, facts=frozenset(a for a in belief.facts if not gone & set(a.args)),
                                 log_odds={a: l for a, l in belief.log_odds.items() if not gone & set(a.args)})
                why = dict(assoc.why_dropped or {})
                notes = tuple(f"{n} dropped: {why.get(n, 'a false detection')}" for n in assoc.dropped)
            tell = getattr(self.perceiver, "named", None)
            if tell is not None:
                tell({o.name: o.type for o in assoc.objects})
            perception = note_perception(found, assoc, getattr(self.perceiver, "last_detection", {}))
        else:
            assoc = associate(belief.objects, found, step)
            observed = obs.facts
        new_objects = [o for o in assoc.objects if o.name in assoc.new]
        facts = take_self_state(belief.facts, observed, assoc.alias,
                                property_atoms(new_objects, self.domain) if new_objects else ())
        tentative = tentative_at(assoc.objects, self.confidence)
        staged = replace(belief, objects=assoc.objects, facts=facts, tentative=tentative)
        questions = self._questions(list(assoc.visible), staged, obs)
        answers = self.perceiver.evaluate(obs, questions)
        whole = views_of(obs.cameras)  # an answer that names no view was read off all of them
        answers = tuple(a if a.view is not None or whole is None else replace(a, view=whole) for a in answers)
        updated, fused, more = update_beliefs(belief, assoc, facts, answers, assumed_wrong=self.assumed_wrong,
                                              confidence=self.confidence, sticky=self.assumed_sticky,
                                              sensed=obs.sensed, view=whole)
        # New to the planner: objects just known to exist (founded so, or tentative until now).
        known_new = tuple(o.name for o in assoc.objects if o.name not in tentative
                          and (o.name in assoc.new or o.name in belief.tentative))
        if perception:
            perception["tentative"] = {o.name: round(probability(o.existence), 4) for o in assoc.objects
                                       if o.name in tentative}
            perception["confirmed"] = [n for n in known_new if n in belief.tentative]
            perception["why_dropped"] = dict(assoc.why_dropped or {})
        return Perceived(updated, tuple(answers), known_new, fused.contradictions + more + notes, assoc.visible,
                         fused.changed, perception)

    def _questions(self, visible: list[str], belief: RobotBelief, obs: Observation) -> list[Atom]:
        # Asked about tentative objects too: where one lies (in a drawer about to close) says
        # where a camera should see it, and it is known the moment its existence is.
        types = {**{o.name: o.type for o in belief.objects}, ROBOT: "robot"}
        names = sorted(set(visible) | {ROBOT})
        out = []
        for pred, info in PREDICATES.items():
            if info.kind != "visual" or pred not in self.relevant:
                continue
            for combo in _combos(self.domain.predicates[pred], {n: types[n] for n in names}, self.domain):
                out.append(Atom(pred, combo))
        if obs.sensed is not None:
            if obs.sensed not in out:
                out.append(obs.sensed)
        elif obs.shows_contents:
            # A fully observable scene shows what the visible containers hold without an
            # observation action: ask about every content the domain could observe.
            shown = set(visible)
            out.extend(sorted({a.observe for a in self._ground(belief).actions
                               if a.observe is not None and kind_of(a.observe.pred) == "sensed" and set(a.observe.args) <= shown}))
        return out

    # -- planning --------------------------------------------------------------------

    def translate(self, belief: RobotBelief, *, likely_only: bool = True,
                  confidence: float | None = None) -> tuple[ClassicalTask, GroundTask]:
        """The K-translation of what the belief knows at ``confidence`` (default: the config's), with
        the looks the evidence allows (see ``restrict_looks``)."""
        g = self._ground(belief)
        fl, own = self._fluent_sets(g)
        known = belief.at(self.confidence if confidence is None else confidence)
        known_true = known.known_true
        kt = known_true & fl
        kf = ((known.known_false & fl) | own) - known_true  # as known.value(a) is False, set-wise
        ct = self.translator.k(g, kt, kf)
        hopes = None if likely_only else _precondition_atoms(g)
        return restrict_looks(ct, belief, hopes=hopes), g

    def _fluent_sets(self, g: GroundTask) -> tuple[frozenset[Atom], frozenset[Atom]]:
        """The task's fluents, and those of them the robot knows false unless known true (its own state, properties)."""
        cached = self._fluents_of
        if cached is None or cached[0] is not g:
            fl = frozenset(g.fluents)
            cached = (g, fl, frozenset(a for a in fl if kind_of(a.pred) in ("robot", "property")))
            self._fluents_of = cached
        return cached[1], cached[2]

    def plan_over(self, belief: RobotBelief) -> tuple[list | None, GroundTask, object, float]:
        """Plan for the outcomes the evidence leans to; where that has no plan, hope against the
        evidence for what stands in the way of acting; where that has none either, doubt the
        least certain knowledge (its looks become possible again), a few times at most.

        Returns the plan (None: none found), the ground task, the planner's result (its
        seconds: every attempt's) and the confidence threshold the plan was made at."""
        seconds = 0.0
        attempts = [(self.confidence, True), (self.confidence, False)]
        attempts += [(c, False) for c in _doubt_levels(belief, self.confidence, self.config.doubt_levels)]
        result = None
        for c, likely in attempts:
            if result is not None and not likely and not _has_lean(belief.at(c)):
                continue  # nothing to hope against: the same task again
            ct, g = self.translate(belief, likely_only=likely, confidence=c)
            result = self.planner.plan(ct)
            seconds += result.seconds
            if result.solved:
                break
        result = replace(result, seconds=seconds)
        if not result.solved:
            return None, g, result, c
        return [ct.action_named(n).origin for n in result.plan], g, result, c

    # -- the mind the loop (bklva.agent.core) runs ------------------------------------------

    @property
    def limits(self) -> Limits:
        return Limits(self.config.max_steps, self.config.max_planner_calls)

    def start(self, env: Environment, seed: int | None, observer: EpisodeObserver | None) -> tuple[Turn, Stop | None, dict]:
        """Reset ``env`` and fold its first observation into an empty belief: the first turn, a
        stop where the perceiver failed, and what the first observation gave (``initial``)."""
        belief = RobotBelief()
        obs = env.reset(seed=seed)
        try:
            seen = self.update(belief, obs, 0, getattr(env, "resolve", None))
        except ModelError as exc:
            return Turn(belief), Stop(False, f"stuck: model error: {exc.message}"), {}
        belief = seen.belief
        known = belief.at(self.confidence)
        initial = {"visible": list(seen.visible), "objects": [_object_record(o) for o in belief.objects],
                   "known_true": sorted(map(str, known.known_true)), "known_false": sorted(map(str, known.known_false)),
                   "answers": [(str(a.atom), a.value, a.explanation) for a in seen.answers if a.value is not None],
                   "posteriors": _posteriors(belief, seen.changed), "confidence": self.config.confidence,
                   "assumed_wrong": self.assumed_wrong, "perception": seen.perception}
        if observer:
            observer.start(initial, obs, known)
        return Turn(belief, confidence=self.config.confidence), None, initial

    def knows(self, belief: RobotBelief, formula) -> bool:
        return belief.at(self.confidence).knows(formula)

    def plan(self, turn: Turn):
        # Before a new plan, a look at where an object seen but not known to exist may be (not
        # before the first plan, nor twice in a row: a plan comes between two such looks).
        if turn.steps and not turn.steps[-1].action.startswith(f"({POSITION_LOOK} "):
            look, why = self._position_look(turn)
            if look is not None:
                return look, (), "look", replace(turn, reason=why)
        if self.nothing_confirmed(turn.belief):
            return None, (), "no object known to exist", turn
        plan, _, result, confidence = self.plan_over(turn.belief)
        call = PlannerCall("k", result.status.value, result.seconds,
                           len(result.plan) if result.plan is not None else None, 0, turn.reason)
        return plan, (call,), result.status.value, replace(turn, confidence=confidence)

    def when_goal_known(self, turn: Turn):
        # The goal covers the objects known to exist: look at where the others may be first.
        look, why = self._position_look(turn, self.quantified_types() if self.may_miss_objects() else ())
        if look is not None:
            return look, why + "; the goal is known over the objects known to exist", turn
        # A goal over a kind of object none of which was ever seen holds vacuously: look first.
        missing = self.unseen_goal_types(turn.belief)
        look, explored = self._look_around(turn.belief, turn.explored, missing)
        if look is None and not missing and self.may_miss_objects():
            # A detector that misses may have missed one of the kind the goal speaks of every one
            # of: before ending, turn the body camera once to each known place things stand on.
            every = self.quantified_types()
            look, explored = self._look_around(turn.belief, explored, every, places_only=True)
            if look is not None:
                return look, (f"looking around from {look[0].action.args[-1]} before ending: the goal speaks of "
                              f"every {', '.join(every)}, and the detector may have missed one"), \
                    replace(turn, explored=explored)
        turn = replace(turn, explored=explored)
        if look is None:
            left = self.unconfirmed(turn.belief)
            return None, "goal known to hold" + (
                f" over the objects found (no {', '.join(missing)} seen after {len(explored)} looks around)"
                if missing else "") + (f"; never confirmed, left out of the goal: {left}" if left else ""), turn
        return look, f"looking for {', '.join(missing)}: the goal speaks of them, none seen yet", turn

    def when_no_plan(self, turn: Turn, status: str):
        # What the goal names may simply not have been in view yet: look around first.
        missing = self.unseen_goal_types(turn.belief) + self.unfound_goal_objects(turn.belief)
        spent = tuple(sorted(map(str, turn.belief.spent)))  # looks that would repeat an image: look elsewhere first
        look, explored = self._look_around(turn.belief, turn.explored, missing or spent)
        turn = replace(turn, explored=explored)
        if look is None:
            # What the plan lacks may be an object seen but not yet known to exist: look at it.
            look, why = self._position_look(turn)
            if look is not None:
                return look, why + "; no plan over the objects known to exist", turn
            left = self.unconfirmed(turn.belief)
            if self.nothing_confirmed(turn.belief):
                return None, (f"stuck: no object could be confirmed to exist (seen but never confirmed: {left})"), turn
            return None, (f"stuck: no plan from the current belief ({status})"
                          + (f"; {', '.join(missing)} not found after {len(explored)} looks around" if missing else "")
                          + (f"; seen but never confirmed: {left}" if left else "")
                          + (f"; looking again at {', '.join(spent)} from here would only repeat images already "
                             "used" if spent else "")), turn
        if not missing:
            return look, f"looking from elsewhere: looking again at {', '.join(spent)} would repeat an image", turn
        return look, f"looking for {', '.join(missing)}: the goal needs them, none seen yet", turn

    def known(self, turn: Turn, atom: Atom) -> bool | None:
        # Every step's views are asked afresh, so a planned look may have become needless.
        return turn.belief.at(turn.confidence).value(atom)

    def on_the_way(self, turn, origin, rest):
        return None  # every step's views are read anyway: nothing to sense on the way

    def after_the_way(self, turn, observed, value, origin, rest):
        return None

    def together(self, belief, action):
        return None

    def worth_together(self, belief, action) -> bool:
        return False

    def after_together(self, turn, action_name):
        return None

    def execute(self, env: Environment, act: Act):
        t0 = time.perf_counter()
        obs, info = env.step(act.action.name)
        return obs, info, getattr(env, "resolve", None), t0

    def absorb(self, turn: Turn, act: Act, outcome) -> Absorbed:
        """Progress the belief by the action's effects, then fold the new views into it: the
        step's record and a reason to replan where something differs from what the plan assumed."""
        obs, info, resolve, t0 = outcome
        origin, action, belief, n = act.origin, act.action, turn.belief, len(turn.steps) + 1
        look_again = action.observe is not None and action.observe in belief.log_odds
        if not info.legal:
            rec = StepRecord(n, action.name, False, origin.value, plan=act.plan, seconds=time.perf_counter() - t0,
                             look_again=look_again)
            return Absorbed(belief, rec, stop=Stop(False, f"illegal transition: {info.reason}"), shown=obs,
                            view=belief.at(self.confidence))
        after = progress(belief, action, self.confidence)
        effect_changed = tuple(a for a in after.log_odds if belief.log_odds.get(a) != after.log_odds[a])
        try:
            seen = self.update(after, obs, n, resolve)
        except ModelError as exc:
            return Absorbed(belief, stop=Stop(False, f"stuck: model error: {exc.message}"))
        after = seen.belief
        if action.schema == POSITION_LOOK:
            looked = action.args[-1]
            after = replace(after, objects=tuple(replace(o, looked_at=o.looked_at + 1) if o.name == looked else o
                                                 for o in after.objects))
        sensed_value = after.at(self.confidence).value(action.observe) if action.observe is not None else None
        replan = self._surprise(act, after, seen, sensed_value)
        changed = tuple(dict.fromkeys(effect_changed + seen.changed))
        rec = StepRecord(
            n, action.name, True, origin.value, str(action.observe) if action.observe else None,
            sensed_value, tuple(seen.visible),
            tuple((str(a.atom), a.value, a.explanation) for a in seen.answers if a.value is not None),
            tuple(seen.new), *_belief_change(belief.at(self.confidence), after.at(self.confidence)),
            tuple(seen.contradictions), replan, act.plan, time.perf_counter() - t0,
            tuple(_posteriors(after, changed)), look_again,
            {**seen.perception, "environment": info.note} if getattr(info, "note", "") else seen.perception,
        )
        return Absorbed(after, rec, replan, shown=obs, view=after.at(self.confidence))

    def _surprise(self, act: Act, belief: RobotBelief, seen: Perceived, sensed_value: bool | None) -> str | None:
        """Why the plan in force no longer holds after a step, or None."""
        origin, action = act.origin, act.action
        if action.observe is not None:
            if sensed_value is None:
                p = belief.probability(action.observe)
                if p is None:
                    return f"{action.observe} could not be observed"
                return f"{action.observe} still uncertain (P={p:.3f}, confidence {self.config.confidence:g} needed)"
            if origin.value is not None and sensed_value != origin.value:
                return f"{action.observe} observed {str(sensed_value).lower()}, plan assumed {str(origin.value).lower()}"
        if seen.new:
            return "new object" + ("s " if len(seen.new) > 1 else " ") + ", ".join(seen.new)
        gone = sorted(_named_in(act.plan[1:]) - set(belief.types) - set(self.domain.constants))
        if gone:
            return f"{', '.join(gone)} no longer believed to exist: the plan names it"
        for e in action.effects:
            if not e.condition and belief.at(self.confidence).value(e.literal.atom) == (not e.literal.positive):
                return f"expected {e.literal} after {action.name}, observed otherwise"
        return None

    def run(self, env: Environment, *, seed: int | None = None, recorder: EpisodeObserver | None = None) -> Episode:
        """One episode against ``env`` (``bklva.agent.core.run``), seen by ``recorder`` as it happens."""
        start = time.perf_counter()
        self.translator.clear()  # an episode's plans never depend on the episodes before it
        first, stop, initial = self.start(env, seed, recorder)
        return core.run(self, env, first, self.limits, observer=recorder, initial=initial, start=start, stop=stop)


def restrict_looks(ct: ClassicalTask, belief: RobotBelief, *, hopes: frozenset[Atom] | None = None) -> ClassicalTask:
    """Drop the sensing outcomes the evidence argues against, and looks at facts never observed.

    For an atom the belief has evidence on but does not yet know, the plan may assume only the
    outcome the evidence leans to - or, for atoms in ``hopes``, either outcome (the planner then
    hopes against the evidence; the agent passes the atoms some precondition reads, never the
    goal's alone, so a goal is never "looked" true against the evidence). Visual facts can be
    looked at again only where there is some evidence (an answer, or an effect that made it
    uncertain; evidence balanced at even odds allows either outcome): with none, the atom was never in view,
    and the K-replanner's optimism would otherwise look goals true. Without evidence a sensed
    atom keeps both outcomes, as the K-translation gives them; with an exact perceiver nothing
    is dropped but those looks.
    """
    keep = []
    for a in ct.actions:
        o = a.origin
        if o.kind == "sense":
            atom = o.action.observe
            evidence = atom in belief.log_odds and atom not in belief.withheld
            lean = belief.lean(atom) if evidence else None
            if (kind_of(atom.pred) == "visual" and not evidence) or atom in belief.spent:
                continue  # never seen, or just looked at again from the same image to no avail
            if lean is not None and lean != o.value and (hopes is None or atom not in hopes):
                continue
        keep.append(a)
    if len(keep) == len(ct.actions):
        return ct
    return with_actions(ct, tuple(keep))  # the SAS writer then reuses what it indexed of ``ct``


def _precondition_atoms(g: GroundTask) -> frozenset[Atom]:
    return frozenset(a for act in g.actions if act.observe is None for a in atoms_of(act.precondition))


def _doubt_levels(belief: RobotBelief, confidence: float, n: int) -> list[float]:
    """Confidence thresholds just above the posteriors of the least certain atoms known at ``confidence``
    (finite evidence)."""
    t = threshold(confidence)
    strengths = sorted({abs(l) for l in belief.log_odds.values() if t <= abs(l) < float("inf")})
    out = []
    for l in strengths[:n]:
        c = probability(l + 1e-6)
        if c < 1.0:
            out.append(c)
    return out


def _belief_change(before: Knowing, after: Knowing) -> tuple[tuple[str, ...], ...]:
    """Atoms newly known true, newly known false, and no longer known, read by ``value`` (so the
    robot's own state, false when absent, reads as known false, not as lost)."""
    atoms = before.known_true | before.known_false | after.known_true | after.known_false
    was = {a: before.value(a) for a in atoms}
    now = {a: after.value(a) for a in atoms}
    return (tuple(sorted(str(a) for a in atoms if now[a] is True and was[a] is not True)),
            tuple(sorted(str(a) for a in atoms if now[a] is False and was[a] is not False)),
            tuple(sorted(str(a) for a in atoms if now[a] is None and was[a] is not None)))


def _has_lean(known: Knowing) -> bool:
    """Whether some atom has evidence that is not yet knowledge (so outcomes were dropped)."""
    kt, kf = known.known_true, known.known_false
    return any(l != 0 and a not in kt and a not in kf for a, l in known.belief.log_odds.items())


def _named_in(plan) -> set[str]:
    """The object names the actions of a plan in force (as the record shows it) take as arguments."""
    return {a for step in plan for a in step.split(" [", 1)[0].strip().strip("()").split()[1:]}


def _object_record(o: BeliefObject) -> dict:
    """An object as a record holds it: its existence as a probability (1 for a certain one)."""
    out = asdict(o)
    out["existence"] = round(probability(o.existence), 4)
    if not out["candidate"]:
        del out["candidate"]  # only an object put down and seen once since has one
    return out


def _posteriors(belief: RobotBelief, atoms) -> list[tuple[str, float]]:
    out = []
    for a in atoms:
        p = belief.probability(a)
        if p is not None:
            out.append((str(a), round(p, 4)))
    return out


def _predicates_read(domain, goal: Formula) -> frozenset[str]:
    formulas = [a.precondition for a in domain.actions] + [goal]
    return frozenset(n.pred for f in formulas for n in subformulas(f) if isinstance(n, Atom))


def _combos(argtypes, types: dict[str, str], domain):
    pools = [[n for n in sorted(types) if domain.is_subtype(types[n], t)] for t in argtypes]
    out = [()]
    for pool in pools:
        out = [c + (n,) for c in out for n in pool]
    return out
