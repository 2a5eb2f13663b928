"""The closed-loop agent for contingent problems: plan over the belief, act, sense, replan.

At each replanning step the belief's known literals become the initial state of
the K-translation; when that translation has no plan (it has lost knowledge the
belief still has, as in ``localize``), the world-tagged translation plans over
the possible worlds themselves. The agent executes a plan's real actions in
order, checks before each that its precondition is known (the execution
monitor), and replans as soon as an observation contradicts the outcome the
plan assumed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from bklva.belief.state import Belief, LiteralBelief, initial_belief
from bklva.compile.classical import CAction, ClassicalTask, Origin
from bklva.agent.lookahead import DECISIVE, failure_points, worth_sensing
from bklva.compile.incremental import Translator
from bklva.compile.ktranslate import changing_clauses
from bklva.envs.contingent import ContingentSimulator
from bklva.errors import BeliefError
from bklva.pddl.ground import GroundAction, GroundTask
from bklva.planners.fast_downward import FastDownward, FastDownwardConfig, PlanResult, PlanStatus

TRANSLATIONS = ("auto", "k", "tagged")
COST_SCALE = 10  # planner costs are integers: one real action costs this much
# Off by default: on the CLG benchmarks' first 10 hidden worlds (docs/plan-quality.md) a weight
# of 4 (the best of 2, 3, 4, 6 and 8) saves actions on most instances but not on all of them,
# and the cost-aware search it needs costs planning time.
DEFAULT_ASSUMPTION_WEIGHT = 0.0
# A cost-aware search (lama-first's heuristics, with costs; weighted A*, w=3).
COST_AWARE_SEARCH = (
    "let(hlm, eval_modify_costs(landmark_sum(lm_factory=lm_reasonable_orders_hps(lm_rhw()),pref=false),"
    "cost_type=plusone),let(hff, eval_modify_costs(ff(),cost_type=plusone),"
    "lazy_wastar([hff,hlm],preferred=[hff,hlm],w=3)))"
)

# lama-first's heuristics in a lazy weighted A* (w=2) over the task's own costs (every action
# 1, inference 0): plans closer to the shortest under the same optimistic assumptions. The
# agent's default search (``default_planner``): with sensing on the way, it executed no more
# actions than lama-first on any CLG benchmark instance and fewer on clog, colorballs and
# wumpus (docs/plan-quality.md); alone, it had cost actions on wumpus07.
WASTAR_SEARCH = (
    "let(hlm, landmark_sum(lm_factory=lm_reasonable_orders_hps(lm_rhw()),pref=false), "
    "let(hff, ff(), lazy_wastar([hff,hlm],preferred=[hff,hlm],w=2)))"
)


def default_planner(**limits) -> FastDownwardConfig:
    """The contingent agent's planner: Fast Downward with ``WASTAR_SEARCH`` (``limits``: the other
    ``FastDownwardConfig`` fields, time and memory limits, input)."""
    return FastDownwardConfig(alias=None, search=WASTAR_SEARCH, **limits)


def cost_aware_planner(config: FastDownwardConfig | None = None) -> FastDownward:
    """Fast Downward with ``COST_AWARE_SEARCH`` and ``config``'s limits and input."""
    base = config or FastDownwardConfig()
    return FastDownward(replace(base, alias=None, search=COST_AWARE_SEARCH))


def sense_early(task: ClassicalTask, plan: list[CAction]) -> list[CAction]:
    """``plan`` with each sensing outcome moved as early as it commutes with what precedes it.

    A sensing action moves before an action that neither changes what the sensing reads
    nor reads or changes what the sensing yields (derived fluents read through the rules
    that derive them); such neighbours commute, so the plan stays valid and ends in the
    same state. Sensing early finds out a wrong assumption before the actions that were
    only worth doing under it are executed. Sensing actions keep their order among
    themselves.
    """
    rules: dict[int, list[tuple]] = {}
    for r in task.axioms:
        rules.setdefault(r.head, []).append(r.body)
    closure: dict[int, frozenset[int]] = {}

    def basic(f: int) -> frozenset[int]:
        """The fluents ``f`` depends on (itself, and through rules the ones it is derived from)."""
        if f in closure:
            return closure[f]
        closure[f] = frozenset({f})  # guards against cycles
        out, todo = {f}, [f]
        while todo:
            g = todo.pop()
            for body in rules.get(g, ()):
                for h, _ in body:
                    if h not in out:
                        out.add(h)
                        todo.append(h)
        closure[f] = frozenset(out)
        return closure[f]

    def reads(a: CAction) -> frozenset[int]:
        fl = {f for f, _ in a.precondition} | {f for e in a.effects for f, _ in e.condition}
        return frozenset().union(*(basic(f) for f in fl)) if fl else frozenset()

    def writes(a: CAction) -> frozenset[int]:
        return frozenset(e.fluent for e in a.effects)

    out: list[CAction] = []
    for a in plan:
        i = len(out)
        if a.origin.kind == "sense":
            ra, wa = reads(a), writes(a)
            while i > 0:
                b = out[i - 1]
                if b.origin.kind == "sense" or writes(b) & ra or wa & (reads(b) | writes(b)):
                    break
                i -= 1
        out.insert(i, a)
    return out


@dataclass(frozen=True)
class AgentConfig:
    """``translation``: ``auto`` (K first, tagged when K finds no plan), ``k`` or ``tagged``.

    ``max_steps`` bounds executed actions; ``tagged_max_worlds`` bounds the tags of the
    tagged translation (a seeded sample is used beyond it). Beliefs of more than
    ``max_worlds`` worlds are tracked as known literals only, and then only the
    K-translation plans.

    ``track_clauses``: initial clauses over atoms that actions change are handed to the
    K-translation while the exact belief says they still hold (see ``k_translate``'s
    ``holding``), so the plan can draw what an observation implies through them. Off by
    default: the exact belief already draws those inferences at every replan, and on the
    CLG benchmarks tracking changed no instance's plans but clog7's, for the worse
    (docs/plan-quality.md).

    ``sense_early``: each plan's sensing actions are executed as early as they commute
    with the actions before them (``sense_early``), so a wrong assumption is found out
    before the actions that only it made worth doing.

    ``sense_on_the_way``: before each physical action, an observation the plan does not
    ask for is made where one of its outcomes would show the plan lost in most of the
    belief's possible worlds left with it (``bklva.agent.lookahead``) and the physical
    actions that saves, expected over the worlds, exceed its cost (``sensing_cost``).

    Costs the planner sees (they matter only to a cost-aware search, see
    ``COST_AWARE_SEARCH``): every real action costs 1, a sensing action ``sensing_cost``;
    assuming a sensing outcome ``v`` that holds in a fraction ``P`` of the belief's
    possible worlds adds ``assumption_weight * log2(1 / P)`` - the actions a wrong guess
    is expected to cost per bit of surprise - so the planner prefers plans whose
    assumptions are likely (under an even split every outcome costs the same). Where the
    worlds are not enumerated every outcome counts as even.
    """

    translation: str = "auto"
    max_steps: int = 500
    max_planner_calls: int = 300
    tagged_max_worlds: int = 96
    max_worlds: int = 100_000
    seed: int = 0
    sensing_cost: float = 1.0
    assumption_weight: float = DEFAULT_ASSUMPTION_WEIGHT
    track_clauses: bool = False
    sense_early: bool = True
    sense_on_the_way: bool = True

    @property
    def sets_costs(self) -> bool:
        """Whether the planner sees costs other than 1 per action."""
        return self.sensing_cost != 1.0 or self.assumption_weight != 0.0

    def __post_init__(self):
        if not (self.sensing_cost >= 0 and math.isfinite(self.sensing_cost)):
            raise ValueError(f"sensing cost must be a finite number >= 0, not {self.sensing_cost}")
        if not (self.assumption_weight >= 0 and math.isfinite(self.assumption_weight)):
            raise ValueError(f"assumption weight must be a finite number >= 0, not {self.assumption_weight}")


@dataclass(frozen=True)
class ExecutedStep:
    action: str  # ground PDDL action of the original domain, e.g. "(move p1-1 p1-2)"
    observed: str | None = None  # the atom a sensing action observed
    value: bool | None = None  # what it returned
    expected: bool | None = None  # what the plan assumed
    # An observation made by the step before it, as part of that action (a domain whose
    # actions sense several things at once: ``Domain.sensing_groups``): no action of its own.
    free: bool = False


@dataclass(frozen=True)
class PlannerCall:
    translation: str
    status: str
    seconds: float
    plan_length: int | None
    belief_worlds: int
    reason: str  # why this call was made


@dataclass(frozen=True)
class Episode:
    solved: bool
    reason: str
    steps: tuple[ExecutedStep, ...]
    calls: tuple[PlannerCall, ...]
    wall_seconds: float

    @property
    def executed(self) -> int:
        """Actions executed (observations made as part of another action do not count)."""
        return sum(1 for s in self.steps if not s.free)

    @property
    def sensing_steps(self) -> int:
        return sum(1 for s in self.steps if s.observed is not None and not s.free)

    @property
    def planning_seconds(self) -> float:
        return sum(c.seconds for c in self.calls)


@dataclass
class _Plan:
    steps: list[Origin] = field(default_factory=list)


class ContingentAgent:
    """Runs one episode against an environment, never reading its hidden state."""

    def __init__(self, task: GroundTask, planner: FastDownward, config: AgentConfig | None = None,
                 progress: Callable[[str, str], None] | None = None, cost_planner: FastDownward | None = None):
        """``progress(stage, kind)`` hears each translation start ("translate") and end
        ("translated"), for a caller that shows progress on large tasks.

        ``cost_planner`` (default: ``cost_aware_planner`` with ``planner``'s limits, where
        the config sets costs) plans the K-translations whose costs the config changes;
        ``planner`` plans the rest."""
        self.task = task
        self.planner = planner
        self.config = config or AgentConfig()
        if cost_planner is None and self.config.sets_costs:
            cost_planner = cost_aware_planner(planner.config)
        self.cost_planner = cost_planner
        self.progress = progress
        if self.config.translation not in TRANSLATIONS:
            raise ValueError(f"unknown translation {self.config.translation!r}")
        self._initial_belief = initial_belief(task, self.config.max_worlds)
        # Reuses a translation where a fresh one would be the same task, so plans stay as they were.
        self.translator = Translator(exact=True)
        self._changing = changing_clauses(task)
        self._sensing = tuple(a for a in task.actions if a.observe is not None)
        # The sensing actions that observe together with each ground action (sensing_groups).
        domain = task.source.domain
        self._together: dict[str, tuple[GroundAction, ...]] = {}
        if domain.sensing_groups:
            keyed: dict[tuple, list[GroundAction]] = {}
            key_of: dict[str, tuple] = {}
            for a in task.actions:
                g = domain.sensing_group(a.schema)
                if g is not None:
                    key = (g[0], a.args[:g[1]])
                    key_of[a.name] = key
                    if a.observe is not None:
                        keyed.setdefault(key, []).append(a)
            self._together = {name: tuple(keyed.get(key, ())) for name, key in key_of.items()}

    def _sense_together(self, action: GroundAction, env: ContingentSimulator, belief, steps: list) -> Belief | LiteralBelief:
        """The observations ``action`` makes as part of itself (``Domain.sensing_groups``): every
        sensing action of its group whose atom is unknown and whose precondition is known."""
        for s in self._together.get(action.name, ()):
            if s is action or belief.value(s.observe) is not None or not belief.knows(s.precondition):
                continue
            sensed = self._observe(env, belief, steps, s, None, free=True)
            if sensed is None:  # the belief knew its precondition, so the world must allow it
                raise BeliefError(f"{s.name} senses together with {action.name} but is illegal in the world")
            belief, _ = sensed
        return belief

    @staticmethod
    def _observe(env: ContingentSimulator, belief, steps: list, action: GroundAction, expected: bool | None,
                 free: bool = False):
        """Execute the sensing ``action``, record it in ``steps`` and take its outcome into ``belief``:
        ``(belief, value)``, or None (nothing recorded) where the world does not allow it. A
        contradicting outcome raises ``BeliefError`` after it is recorded."""
        outcome = env.step(action)
        if not outcome.legal:
            return None
        value = bool(outcome.observation)
        steps.append(ExecutedStep(action.name, str(action.observe), value, expected, free=free))
        return belief.observe(action.observe, value), value

    def _on_the_way(self, origin: Origin, plan: list[Origin], belief: Belief) -> GroundAction | None:
        """A sensing action worth making before ``origin`` (``bklva.agent.lookahead``), or None."""
        if not any(o.kind == "sense" for o in plan):
            return None  # no assumption left that an observation could show wrong
        candidates = [s for s in self._sensing
                      if belief.value(s.observe) is None and belief.knows(s.precondition)]
        best = worth_sensing([origin, *plan], belief.worlds, candidates, self.config.sensing_cost)
        return None if best is None else best[0]

    @staticmethod
    def _contradicted(plan: list[Origin], belief) -> Origin | None:
        """The first sensing outcome the rest of ``plan`` assumes that the belief knows to be otherwise."""
        for o in plan:
            if o.kind == "sense" and belief.value(o.action.observe) == (not o.value):
                return o
        return None

    def _translate(self, kind: str, belief: Belief | LiteralBelief, rng: np.random.Generator) -> ClassicalTask:
        if kind == "k":
            if belief.worlds is None or not self.config.track_clauses:
                return self.translator.k(self.task, belief.known_true, belief.known_false)
            return self.translator.k(self.task, belief.known_true, belief.known_false,
                                     belief.holding(self._changing))
        worlds = belief.worlds
        if len(worlds) > self.config.tagged_max_worlds:
            idx = sorted(rng.choice(len(worlds), self.config.tagged_max_worlds, replace=False))
            worlds = tuple(worlds[i] for i in idx)
        return self.translator.tagged(self.task, worlds)

    def _costed(self, ctask: ClassicalTask, belief: Belief | LiteralBelief) -> ClassicalTask:
        """``ctask`` with the costs of ``AgentConfig`` (unchanged when they are the translation's own)."""
        cfg = self.config
        if not cfg.sets_costs:
            return ctask
        worlds = belief.worlds
        share: dict = {}

        def cost(a) -> int:
            o = a.origin
            if o.kind == "infer":
                return a.cost
            if o.kind == "act":
                return COST_SCALE
            p = o.action.observe
            if p not in share:
                share[p] = (sum(1 for w in worlds if p in w) / len(worlds)) if worlds is not None else 0.5
            prob = share[p] if o.value else 1.0 - share[p]
            surprise = math.log2(1.0 / prob) if prob > 0 else 16.0
            return max(0, round(COST_SCALE * (cfg.sensing_cost + cfg.assumption_weight * surprise)))

        actions = tuple(a if (c := cost(a)) == a.cost else replace(a, cost=c) for a in ctask.actions)
        return replace(ctask, actions=actions)

    def _plan(self, belief: Belief | LiteralBelief, rng, calls: list[PlannerCall], reason: str) -> tuple[list[Origin] | None, PlanResult | None]:
        kinds = {"auto": ("k", "tagged"), "k": ("k",), "tagged": ("tagged",)}[self.config.translation]
        if belief.worlds is None:
            kinds = tuple(k for k in kinds if k == "k") or ("k",)  # no worlds to tag
        result = None
        for kind in kinds:
            if self.progress is not None:
                self.progress("translate", kind)
            plain = self._translate(kind, belief, rng)
            ctask = self._costed(plain, belief) if kind == "k" else plain
            if self.progress is not None:
                self.progress("translated", kind)
            planner = self.cost_planner if (self.cost_planner is not None and ctask is not plain) else self.planner
            result = planner.plan(ctask)
            calls.append(PlannerCall(kind, result.status.value, result.seconds,
                                     len(result.plan) if result.plan is not None else None, len(belief), reason))
            if result.solved:
                steps = [ctask.action_named(n) for n in result.plan]
                if self.config.sense_early:
                    steps = sense_early(ctask, steps)
                return [a.origin for a in steps], result
            if result.status not in (PlanStatus.UNSOLVABLE, PlanStatus.INCOMPLETE):
                break  # a timeout or crash is not a reason to try a bigger task
        return None, result

    def run(self, env: ContingentSimulator, *, seed: int | None = None) -> Episode:
        """One episode; ``seed`` (default: the config's) seeds the tag samples."""
        start = time.perf_counter()
        rng = np.random.default_rng(self.config.seed if seed is None else seed)
        self.translator.clear()  # an episode's plans never depend on the episodes before it
        belief = self._initial_belief
        steps: list[ExecutedStep] = []
        calls: list[PlannerCall] = []
        plan: list[Origin] | None = None
        reason = "initial plan"
        stuck = 0

        def done(solved: bool, why: str) -> Episode:
            return Episode(solved, why, tuple(steps), tuple(calls), time.perf_counter() - start)

        def illegal(a: GroundAction) -> Episode:
            steps.append(ExecutedStep(a.name))
            return done(False, f"illegal step: {a.name} is not applicable in the true world")

        while True:
            if belief.knows(self.task.goal):
                return done(True, "goal known to hold")
            if sum(1 for x in steps if not x.free) >= self.config.max_steps:
                return done(False, f"step limit ({self.config.max_steps}) reached")
            if not plan:
                if len(calls) >= self.config.max_planner_calls:
                    return done(False, f"planner call limit ({self.config.max_planner_calls}) reached")
                plan, result = self._plan(belief, rng, calls, reason)
                if plan is None:
                    status = result.status.value if result is not None else "no planner result"
                    return done(False, f"no plan from the current belief ({status})")
                if not any(o.executes for o in plan):
                    return done(False, "stuck: the plan holds no executable action but the goal is not known")
            origin = plan.pop(0)
            if not origin.executes:
                continue
            action = origin.action
            if not belief.knows(action.precondition):
                # The plan's model knew more than the belief does (a sampled tagged task): replan.
                stuck += 1
                if stuck > 3:
                    return done(False, f"stuck: {action.name} is planned but its precondition is not known")
                plan, reason = None, f"precondition of {action.name} not known"
                continue
            stuck = 0
            if (origin.kind == "act" and self.config.sense_on_the_way and belief.worlds is not None
                    and (extra := self._on_the_way(origin, plan, belief)) is not None):
                try:
                    sensed = self._observe(env, belief, steps, extra, None)
                except BeliefError as exc:
                    return done(False, f"observation contradicts the belief: {exc}")
                if sensed is None:
                    return illegal(extra)
                belief, value = sensed
                fails = failure_points([origin, *plan], belief.worlds)
                if sum(f is not None for f in fails) >= DECISIVE * len(fails):
                    plan, reason = None, f"{extra.observe} observed {str(value).lower()} on the way: the plan fails in most worlds left"
                else:
                    plan.insert(0, origin)
                continue
            if action.observe is not None and belief.value(action.observe) is not None:
                # Already known (observed with an earlier action): nothing to execute.
                if belief.value(action.observe) != origin.value:
                    plan, reason = None, f"{action.observe} known {str(not origin.value).lower()}, plan assumed {str(origin.value).lower()}"
                continue
            if action.observe is None:
                if not env.step(action).legal:
                    return illegal(action)
                steps.append(ExecutedStep(action.name))
                belief = belief.progress(action)
            else:
                try:
                    sensed = self._observe(env, belief, steps, action, origin.value)
                except BeliefError as exc:
                    return done(False, f"observation contradicts the belief: {exc}")
                if sensed is None:
                    return illegal(action)
                belief, value = sensed
                if value != origin.value:
                    plan, reason = None, f"{action.observe} observed {str(value).lower()}, plan assumed {str(origin.value).lower()}"
            if self._together:
                try:
                    belief = self._sense_together(action, env, belief, steps)
                except BeliefError as exc:
                    return done(False, f"observation contradicts the belief: {exc}")
                if plan and (bad := self._contradicted(plan, belief)) is not None:
                    plan, reason = None, (f"{bad.action.observe} observed {str(not bad.value).lower()} with "
                                          f"{action.name}, plan assumed {str(bad.value).lower()}")
