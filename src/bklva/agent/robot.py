"""The paper's Algorithm 1: observe, update the belief, plan, execute - for the robot tasks.

The belief holds the objects believed to exist (type, description, pose where
known) and a three-valued value for every atom over them: known true, known
false, or unknown. At every replanning step the belief becomes a contingent
problem over the objects known *then* (so a lifted goal covers objects found
mid-run), goes through the K-translation and Fast Downward, and the agent
executes the plan's first actions until something differs from what the plan
assumed: a sensing result, a new object, an expected effect not seen, an
unknown precondition.

Belief update policy:

* the robot's own state (gripper, what it holds and reaches) is taken from the
  observation as a whole;
* an answer from the perceiver is a vote for the atom's value; the value is the majority
  of the votes since an action last changed the atom (a tie keeps the value held). Unknown
  answers change nothing, so a known value never reverts to unknown by observation;
* an answer that disagrees with a known value is recorded as a contradiction in the
  episode, whether it overturns the value or is outvoted;
* action effects update the belief as the K-translation models them, and clear the
  votes of the atoms they change.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from typing import Protocol

from bklva.belief.state import LiteralBelief, knows_k
from bklva.compile.incremental import Translator
from bklva.envs.base import Environment, Observation
from bklva.pddl.ground import GroundAction, GroundTask, atoms_of, ground, simplify
from bklva.pddl.model import Atom, ContingentTask, Formula, Problem
from bklva.perception.base import Detection, Perceiver
from bklva.planners.fast_downward import FastDownward
from bklva.tasks import robot_domain
from bklva.tasks.library import property_atoms
from bklva.tasks.predicates import PREDICATES
from bklva.tasks.world import ROBOT

DEFAULT_MAX_STEPS = 200  # ten times the longest default-size optimum, room for many replans
ASSOCIATION_RADIUS = 0.15  # metres: a detection this close to a known object of the same kind is that object


@dataclass(frozen=True)
class BeliefObject:
    name: str
    type: str
    description: str
    position: tuple[float, float, float] | None = None
    discovered_at: int = 0


@dataclass(frozen=True)
class RobotBelief:
    objects: tuple[BeliefObject, ...]
    known_true: frozenset[Atom]
    known_false: frozenset[Atom]
    # Perceiver answers (true, false) per atom since an action last changed it.
    votes: tuple[tuple[Atom, int, int], ...] = ()
    # Drawers some object has been believed to lie in.
    holders: frozenset[str] = frozenset()

    def object(self, name: str) -> BeliefObject | None:
        for o in self.objects:
            if o.name == name:
                return o
        return None

    @property
    def types(self) -> dict[str, str]:
        out = {o.name: o.type for o in self.objects}
        out[ROBOT] = "robot"
        return out

    def value(self, atom: Atom) -> bool | None:
        if atom in self.known_true:
            return True
        if atom in self.known_false:
            return False
        info = PREDICATES.get(atom.pred)
        if info is not None and info.kind in ("robot", "property"):
            return False  # the robot knows its own state and the properties types give
        return None

    def knows(self, formula: Formula) -> bool:
        f = simplify(formula)
        # The closed world of robot state and properties, made explicit for the atoms f reads.
        closed = {a for a in atoms_of(f) if a not in self.known_false and self.value(a) is False}
        return knows_k(f, self.known_true, self.known_false | closed)


@dataclass(frozen=True)
class StepRecord:
    step: int
    action: str
    legal: bool
    expected: bool | None  # what the plan assumed a sensing action would return
    sensed: str | None
    sensed_value: bool | None
    visible: tuple[str, ...]
    answers: tuple[tuple[str, bool | None, str], ...]
    new_objects: tuple[str, ...]
    gained_true: tuple[str, ...]
    gained_false: tuple[str, ...]
    lost: tuple[str, ...]
    contradictions: tuple[str, ...]
    replan: str | None
    plan: tuple[str, ...]  # the plan in force when the action was chosen, this action first
    seconds: float


@dataclass(frozen=True)
class RobotEpisode:
    success: bool
    reason: str
    steps: tuple[StepRecord, ...]
    planner_calls: int
    planning_seconds: float
    wall_seconds: float
    replans: tuple[str, ...]
    initial: dict = field(default_factory=dict)

    @property
    def executed(self) -> int:
        return len(self.steps)


@dataclass(frozen=True)
class RobotAgentConfig:
    max_steps: int = DEFAULT_MAX_STEPS
    max_planner_calls: int = 400
    look_again: int = 3  # times to re-ask the perceiver about one observation when no plan exists


class EpisodeObserver(Protocol):
    """Sees an episode as it happens (the recorder writes it to disk)."""

    def start(self, initial: dict, obs: Observation, belief: RobotBelief) -> None: ...

    def step(self, record: StepRecord, obs: Observation, belief: RobotBelief) -> None: ...

    def end(self, episode: RobotEpisode) -> None: ...


class RobotAgent:
    """Runs one episode; the environment is reached only through ``reset`` and ``step``."""

    def __init__(self, goal: Formula, perceiver: Perceiver, planner: FastDownward | None = None,
                 config: RobotAgentConfig | None = None):
        self.domain = robot_domain()
        self.goal = goal
        self.perceiver = perceiver
        self.planner = planner or FastDownward()
        self.config = config or RobotAgentConfig()
        # Ask only about visual predicates that some precondition or the goal reads.
        self.relevant = _predicates_read(self.domain, goal)
        self._grounded: tuple[tuple, GroundTask] | None = None  # (object set, its ground task)
        self.translator = Translator()  # reuses the translated task between replans (cleared per run)

    # -- belief ---------------------------------------------------------------------

    def _task(self, belief: RobotBelief) -> ContingentTask:
        """The belief's objects as a contingent task in which every visual and sensed atom is open.

        Only the object set (and the properties its types give) shapes the task; what is known
        enters at translation time as the initial state. So one grounding serves every replan
        until an object is discovered.
        """
        types = belief.types
        facts = frozenset(a for a in belief.known_true
                          if PREDICATES.get(a.pred) is not None and PREDICATES[a.pred].kind == "property")
        unknown = set()
        for pred, info in PREDICATES.items():
            if info.kind in ("visual", "sensed"):
                unknown.update(Atom(pred, combo) for combo in _combos(self.domain.predicates[pred], types, self.domain))
        problem = Problem("belief", self.domain.name, types, facts, frozenset(unknown), (), self.goal)
        return ContingentTask(self.domain, problem, {**self.domain.constants, **types})

    def _ground(self, belief: RobotBelief) -> GroundTask:
        key = tuple(sorted(belief.types.items()))
        if self._grounded is None or self._grounded[0] != key:
            self._grounded = (key, ground(self._task(belief)))
        return self._grounded[1]

    def goal_known(self, belief: RobotBelief) -> bool:
        return belief.knows(self._ground(belief).goal)

    def update(self, belief: RobotBelief, obs: Observation, step: int):
        """Fold an observation into the belief; returns (belief, answers, new objects, contradictions)."""
        detections = self.perceiver.detect(obs)
        objects = list(belief.objects)
        names = {o.name for o in objects}
        alias: dict[str, str] = {}
        new: list[str] = []
        for d in detections:
            match = d.name if d.name in names else _associate(d, objects)
            if match is not None:
                alias[d.name] = match
                i = next(k for k, o in enumerate(objects) if o.name == match)
                if d.position is not None:
                    objects[i] = replace(objects[i], position=d.position)
                continue
            objects.append(BeliefObject(d.name, d.type, d.description, d.position, step))
            names.add(d.name)
            alias[d.name] = d.name
            new.append(d.name)
        kt, kf = set(belief.known_true), set(belief.known_false)
        # The robot's own state comes whole from the observation.
        kt = {a for a in kt if PREDICATES.get(a.pred) is None or PREDICATES[a.pred].kind != "robot"}
        kt |= {_rename(a, alias) for a in obs.facts}
        if new:
            kt |= property_atoms([o for o in objects if o.name in new], self.domain)
        types = {o.name: o.type for o in objects}
        types[ROBOT] = "robot"
        visible = sorted({alias[d.name] for d in detections})
        questions = self._questions(visible, types, obs)
        answers = self.perceiver.evaluate(obs, questions)
        contradictions = []
        votes = {a: (t, f) for a, t, f in belief.votes}
        for ans in answers:
            if ans.value is None:
                continue
            atom = ans.atom
            t, f = votes.get(atom, (0, 0))
            t, f = (t + 1, f) if ans.value else (t, f + 1)
            votes[atom] = (t, f)
            old = True if atom in kt else False if atom in kf else None
            # The majority of the answers since the last modelled change decides; a tie keeps
            # what the belief held. Without noise every answer agrees, and this is plain update.
            new_value = True if t > f else False if f > t else (ans.value if old is None else old)
            if old is not None and old != new_value:
                contradictions.append(f"{atom}: was {str(old).lower()}, now observed {str(new_value).lower()} ({t} yes, {f} no)")
            elif old is not None and old != ans.value:
                contradictions.append(f"{atom}: observed {str(ans.value).lower()}, kept {str(old).lower()} ({t} yes, {f} no)")
            (kt if new_value else kf).add(atom)
            (kf if new_value else kt).discard(atom)
        _one_place(kt, kf, votes, contradictions)
        holders = set(belief.holders) | {a.args[1] for a in kt if a.pred == "inside"}
        # A drawer known not to be empty, in which no object was ever seen, still hides what it
        # holds: its emptiness counts as unknown, so the agent looks again instead of declaring
        # a goal over objects it has never seen.
        for a in list(kf):
            if a.pred == "containerempty" and types.get(a.args[0]) == "drawer" and a.args[0] not in holders:
                kf.discard(a)
                contradictions.append(f"{a}: not empty, but nothing seen inside it yet; looking again")
        return (RobotBelief(tuple(objects), frozenset(kt), frozenset(kf), tuple((a, t, f) for a, (t, f) in sorted(votes.items())),
                            frozenset(holders)),
                answers, new, contradictions, visible)

    def _questions(self, visible: list[str], types: dict[str, str], obs: Observation) -> list[Atom]:
        names = sorted(set(visible) | {ROBOT})
        out = []
        for pred, info in PREDICATES.items():
            if info.kind != "visual" or pred not in self.relevant:
                continue
            for combo in _combos(self.domain.predicates[pred], {n: types[n] for n in names}, self.domain):
                out.append(Atom(pred, combo))
        if obs.sensed is not None:
            out.append(obs.sensed)
        elif any(True for a in obs.ground_truth if PREDICATES.get(a.pred) and PREDICATES[a.pred].kind == "sensed"):
            # A fully observable task shows contents without an observation action.
            out.extend(a for a in sorted(obs.ground_truth) if PREDICATES[a.pred].kind == "sensed")
        return out

    # -- planning --------------------------------------------------------------------

    def plan(self, belief: RobotBelief) -> tuple[list | None, GroundTask, object]:
        g = self._ground(belief)
        fl = set(g.fluents)
        kt = {a for a in belief.known_true if a in fl}
        kf = {a for a in fl if belief.value(a) is False}
        ct = self.translator.k(g, kt, kf)
        result = self.planner.plan(ct)
        if not result.solved:
            return None, g, result
        return [ct.action_named(n).origin for n in result.plan], g, result

    # -- the loop ----------------------------------------------------------------------

    def run(self, env: Environment, *, seed: int | None = None, recorder: "EpisodeObserver | None" = None) -> RobotEpisode:
        start = time.perf_counter()
        self.translator.clear()  # an episode's plans never depend on the episodes before it
        obs = env.reset(seed=seed)
        belief = RobotBelief((), frozenset(), frozenset())
        belief, answers, new, contradictions, visible = self.update(belief, obs, 0)
        initial = {"visible": visible, "objects": [asdict(o) for o in belief.objects],
                   "known_true": sorted(map(str, belief.known_true)), "known_false": sorted(map(str, belief.known_false)),
                   "answers": [(str(a.atom), a.value, a.explanation) for a in answers if a.value is not None]}
        if recorder:
            recorder.start(initial, obs, belief)
        steps: list[StepRecord] = []
        replans: list[str] = []
        calls = 0
        planning = 0.0
        plan: list | None = None
        reason = "initial plan"
        stuck = 0
        looks = 0

        def done(success: bool, why: str) -> RobotEpisode:
            ep = RobotEpisode(success, why, tuple(steps), calls, planning, time.perf_counter() - start,
                              tuple(replans), initial)
            if recorder:
                recorder.end(ep)
            return ep

        while True:
            if self.goal_known(belief):
                return done(True, "goal known to hold")
            if len(steps) >= self.config.max_steps:
                return done(False, f"step limit ({self.config.max_steps}) reached")
            if not plan:
                if calls >= self.config.max_planner_calls:
                    return done(False, f"planner call limit ({self.config.max_planner_calls}) reached")
                plan, gtask, result = self.plan(belief)
                calls += 1
                planning += result.seconds
                replans.append(reason)
                if plan is None:
                    if looks < self.config.look_again:
                        # No plan may be a perception error (a wrong "blocked", say): ask the
                        # perceiver about the same observation again before giving up.
                        looks += 1
                        belief, _, new, contradictions, _ = self.update(belief, obs, len(steps))
                        reason = (f"no plan ({result.status.value}); asked the perceiver again"
                                  + (f", {len(contradictions)} answer(s) changed" if contradictions else ""))
                        continue
                    return done(False, f"stuck: no plan from the current belief ({result.status.value})")
                looks = 0
                plan = [o for o in plan if o.executes]
                if not plan:
                    return done(False, "stuck: the plan holds no executable action but the goal is not known")
            origin = plan[0]
            in_force = tuple(_show(o) for o in plan)
            action: GroundAction = origin.action
            if not belief.knows(action.precondition):
                stuck += 1
                if stuck > 3:
                    return done(False, f"stuck: {action.name} is planned but its precondition is not known")
                plan, reason = None, f"precondition of {action.name} not known"
                continue
            stuck = 0
            plan.pop(0)
            t0 = time.perf_counter()
            obs, info = env.step(action.name)
            if not info.legal:
                steps.append(StepRecord(len(steps) + 1, action.name, False, origin.value, None, None, (), (), (),
                                        (), (), (), (), None, in_force, time.perf_counter() - t0))
                if recorder:
                    recorder.step(steps[-1], obs, belief)
                return done(False, f"illegal transition: {info.reason}")
            before = belief
            progressed = LiteralBelief((), belief.known_true, belief.known_false, ()).progress(action)
            changed = (belief.known_true ^ progressed.known_true) | (belief.known_false ^ progressed.known_false)
            belief = replace(belief, known_true=progressed.known_true, known_false=progressed.known_false,
                             votes=tuple(v for v in belief.votes if v[0] not in changed))
            belief, answers, new, contradictions, visible = self.update(belief, obs, len(steps) + 1)
            replan = None
            sensed_value = None
            if action.observe is not None:
                sensed_value = belief.value(action.observe)
                if sensed_value is None:
                    replan = f"{action.observe} could not be observed"
                elif sensed_value != origin.value:
                    replan = f"{action.observe} observed {str(sensed_value).lower()}, plan assumed {str(origin.value).lower()}"
            if replan is None and new:
                replan = "new object" + ("s " if len(new) > 1 else " ") + ", ".join(new)
            if replan is None:
                for e in action.effects:
                    if not e.condition and belief.value(e.literal.atom) == (not e.literal.positive):
                        replan = f"expected {e.literal} after {action.name}, observed otherwise"
                        break
            rec = StepRecord(
                len(steps) + 1, action.name, True, origin.value, str(action.observe) if action.observe else None,
                sensed_value, tuple(visible), tuple((str(a.atom), a.value, a.explanation) for a in answers if a.value is not None),
                tuple(new), tuple(sorted(str(a) for a in belief.known_true - before.known_true)),
                tuple(sorted(str(a) for a in belief.known_false - before.known_false)),
                tuple(sorted(str(a) for a in (before.known_true | before.known_false) - (belief.known_true | belief.known_false))),
                tuple(contradictions), replan, in_force, time.perf_counter() - t0,
            )
            steps.append(rec)
            if recorder:
                recorder.step(rec, obs, belief)
            if replan is not None:
                plan, reason = None, replan


LOCATION = ("on", "inside")  # a movable stands on, or lies inside, one thing at a time


def _one_place(kt: set, kf: set, votes: dict, contradictions: list) -> None:
    """Keep one believed place per movable: the best-supported one, the others become false."""
    places: dict[str, list[Atom]] = {}
    for a in kt:
        if a.pred in LOCATION:
            places.setdefault(a.args[0], []).append(a)
    for m, atoms in places.items():
        if len(atoms) < 2:
            continue
        # An atom with no votes was set by an action's modelled effect: it outweighs one
        # answer against it, not two.
        margin = {a: (votes[a][0] - votes[a][1]) if a in votes else 1.5 for a in atoms}
        keep = max(sorted(atoms), key=lambda a: margin[a])
        for a in atoms:
            if a != keep:
                kt.discard(a)
                kf.add(a)
                contradictions.append(f"{a}: {m} is already believed at {keep}; set false")


def _predicates_read(domain, goal: Formula) -> frozenset[str]:
    from bklva.pddl.model import subformulas

    formulas = [a.precondition for a in domain.actions] + [goal]
    return frozenset(n.pred for f in formulas for n in subformulas(f) if isinstance(n, Atom))


def _show(origin) -> str:
    if origin.kind == "sense":
        return f"{origin.action.name} [expect {'true' if origin.value else 'false'}]"
    return origin.action.name


def _rename(atom: Atom, alias: dict[str, str]) -> Atom:
    return Atom(atom.pred, tuple(alias.get(a, a) for a in atom.args))


def _associate(d: Detection, objects: list[BeliefObject]) -> str | None:
    """A known object of the same type and description near the detection, if any."""
    if d.position is None:
        return None
    best = None
    for o in objects:
        if o.type != d.type or o.description != d.description or o.position is None:
            continue
        dist = sum((a - b) ** 2 for a, b in zip(o.position, d.position)) ** 0.5
        if dist <= ASSOCIATION_RADIUS and (best is None or dist < best[0]):
            best = (dist, o.name)
    return None if best is None else best[1]


def _combos(argtypes, types: dict[str, str], domain):
    pools = [[n for n in sorted(types) if domain.is_subtype(types[n], t)] for t in argtypes]
    out = [()]
    for pool in pools:
        out = [c + (n,) for c in out for n in pool]
    return out
