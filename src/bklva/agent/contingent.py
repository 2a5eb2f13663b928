"""The closed-loop agent for contingent problems: plan over the belief, act, sense, replan.

At each replanning step the belief's known literals become the initial state of
the K-translation; when that translation has no plan (it has lost knowledge the
belief still has, as in ``localize``), the world-tagged translation plans over
the possible worlds themselves. The agent executes a plan's real actions in
order, checks before each that its precondition is known (the execution
monitor), and replans as soon as an observation contradicts the outcome the
plan assumed.

The loop itself is bklva's one loop (``bklva.agent.core``); ``ContingentAgent`` is the
mind it runs for contingent PDDL problems: the exact belief, the translations and
their planner, sensing early, on the way and together.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from bklva.agent import core
from bklva.agent.core import Absorbed, Act, Episode, Limits, PlannerCall, StepRecord, Stop, Turn
from bklva.agent.lookahead import DECISIVE, failure_points, most_informative, worth_sensing
from bklva.belief.implied import implied_clauses
from bklva.belief.state import Belief, LiteralBelief, initial_belief
from bklva.compile.classical import CAction, ClassicalTask, Origin
from bklva.compile.incremental import Translator
from bklva.compile.ktranslate import changing_clauses, k_translate
from bklva.errors import BeliefError
from bklva.limits import check_fields
from bklva.pddl.ground import GroundAction, GroundTask
from bklva.pddl.model import Atom
from bklva.planners.fast_downward import FastDownward, FastDownwardConfig, PlanResult, PlanStatus

__all__ = ["AgentConfig", "ContingentAgent", "ContingentWorld", "Episode", "PlannerCall", "StepRecord",
           "cost_aware_planner", "default_planner", "search_for", "sense_early"]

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


# The default search is chosen per problem by its size: ``WASTAR_SEARCH`` on tasks of at most
# this many ground actions, lama-first's greedy search on larger ones (``search_for``). Measured
# with the defaults (sensing on the way) on the bundled CLG instances (at most 268 ground actions)
# and on larger ones of the same families (benchmarks/generate.py): the weighted A* executed fewer
# actions than lama-first on clog5, clog7, colorballs-04-1 and wumpus07 (247 ground actions) and
# as many on the others but wumpus05; on wumpus 8x8 (326 ground actions) and 10x10 (510) it
# executed more, with more planner calls, and planned up to 8x longer (its w=2 expands more
# states than a greedy search, and its shorter optimistic plans were found wrong more often); on
# doors 9x9 (424) both executed the same actions. A large task whose belief starts with at most
# ``FEW_WORLDS`` possible worlds keeps the weighted A*: few assumptions can be wrong there, so
# its plans are replanned rarely (the slower search is paid few times) and executed nearly
# whole, where their length counts. LW1's own clog p5 (339 ground actions, 8 worlds): the
# weighted A* executed 19.62 actions per run, lama-first 20.25, and with the near-certain A*
# below 19.50; the large generated instances start with thousands of worlds (doors 9x9:
# 6,561; wumpus 8x8: 46,656; wumpus 10x10: too many to count) and keep lama-first.
LARGE_TASK = 300
FEW_WORLDS = 100

# The same heuristics in a lazy A* (w=1): plans nearer the shortest than w=2's, at the price of
# expanding more states. The agent runs it in place of ``WASTAR_SEARCH`` where the belief has at
# most ``NEAR_CERTAIN`` possible worlds (``search_near_certain``): there at most one observation
# is left to be wrong, the plan is executed whole or nearly so, and each action it saves is an
# action saved in the world; and the K-translation has as few unknown atoms as it ever has, so
# the A* stays cheap. Measured with the defaults (benchmarks/clg.py, docs/search-choice.md): on
# LW1's clog p5 it saves world 5's last plan an action (19.50 actions per run, LW1's published
# 19.50; the weighted A* 19.62), on CLG clog5 and clog7 an action in one world each, and it
# changes no other bundled world's actions; with up to 8 worlds it found the same plans,
# slower. It is not used on large tasks, where lama-first plans. No choice between the two
# searches by their plans won wumpus05 back (lama-first 22.5 actions per run, the weighted A*
# 22.9) without losing wumpus07 (33.0 against 32.8 over its 32 worlds): on both, lama-first's
# first plan is shorter and holds in more worlds; taking the shorter or the likelier of the two
# plans at every call cost actions on wumpus05 (23.2).
ASTAR_SEARCH = (
    "let(hlm, landmark_sum(lm_factory=lm_reasonable_orders_hps(lm_rhw()),pref=false), "
    "let(hff, ff(), lazy_wastar([hff,hlm],preferred=[hff,hlm],w=1)))"
)
NEAR_CERTAIN = 2


def default_planner(**limits) -> FastDownwardConfig:
    """The contingent agent's planner: Fast Downward with ``WASTAR_SEARCH`` (``limits``: the other
    ``FastDownwardConfig`` fields, time and memory limits, input); the agent runs lama-first in
    its place on large tasks (``search_for``)."""
    return FastDownwardConfig(alias=None, search=WASTAR_SEARCH, **limits)


def search_for(task: GroundTask, config: FastDownwardConfig, worlds: int = 0) -> FastDownwardConfig:
    """``config`` for ``task``, whose initial belief has ``worlds`` possible worlds (0: not
    counted): the default search (``WASTAR_SEARCH``) stays on tasks of at most ``LARGE_TASK``
    ground actions and on tasks of at most ``FEW_WORLDS`` worlds, and becomes lama-first on the
    others; any other search is kept."""
    few = 0 < worlds <= FEW_WORLDS
    if config.search == WASTAR_SEARCH and len(task.actions) > LARGE_TASK and not few:
        return replace(config, alias="lama-first", search=None)
    return config


def search_near_certain(config: FastDownwardConfig) -> FastDownwardConfig | None:
    """The search for a belief of at most ``NEAR_CERTAIN`` worlds where ``config`` runs the
    default search (``ASTAR_SEARCH``, same limits and input); None where ``config`` runs another."""
    if config.search != WASTAR_SEARCH:
        return None
    return replace(config, alias=None, search=ASTAR_SEARCH)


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

    ``implied_literals``: where the K-translation (and, under ``auto``, the tagged one after
    it) finds no plan, the K-translation is tried once more with the clauses of at most this
    many literals over the atoms no action changes that every world of the exact belief
    satisfies (``bklva.belief.implied``): what only several initial clauses together imply,
    which the K-translation's clause-by-clause inference cannot draw. 0: never.

    ``sense_early``: each plan's sensing actions are executed as early as they commute
    with the actions before them (``sense_early``), so a wrong assumption is found out
    before the actions that only it made worth doing.

    ``sense_on_the_way``: before each physical action, an observation the plan does not
    ask for is made where one of its outcomes would show the plan lost in most of the
    belief's possible worlds left with it (``bklva.agent.lookahead``) and the physical
    actions that saves, expected over the worlds, exceed its cost (``sensing_cost``).

    ``search_by_size``: where the planner runs the default search (``WASTAR_SEARCH``), a
    task of more than ``LARGE_TASK`` ground actions whose belief starts with more than
    ``FEW_WORLDS`` possible worlds is planned by lama-first instead (``search_for``).

    ``near_certain``: where the planner runs the default search (``WASTAR_SEARCH``), a belief
    of at most ``NEAR_CERTAIN`` possible worlds is planned by the A* (``ASTAR_SEARCH``,
    ``search_near_certain``): the plan that is executed whole is planned shortest.

    ``choose_tests``: before a planned observation, another one applicable now is made
    instead where it serves the plan (one of its outcomes settles the planned one) and
    splits the belief's worlds more evenly (``bklva.agent.lookahead.most_informative``):
    a test chosen by expected information rather than by the outcome the plan hopes for.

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
    implied_literals: int = 3
    sense_early: bool = True
    sense_on_the_way: bool = True
    choose_tests: bool = True
    search_by_size: bool = True
    near_certain: bool = True

    @property
    def sets_costs(self) -> bool:
        """Whether the planner sees costs other than 1 per action."""
        return self.sensing_cost != 1.0 or self.assumption_weight != 0.0

    def __post_init__(self):
        check_fields(self, {name: name for name in ("max_steps", "max_planner_calls", "tagged_max_worlds", "max_worlds",
                                                    "seed", "sensing_cost", "assumption_weight", "implied_literals")})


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
        self.config = config or AgentConfig()
        self._initial_belief = initial_belief(task, self.config.max_worlds)
        if (self.config.search_by_size and (chosen := search_for(task, planner.config, self._initial_belief.world_count))
                is not planner.config):
            planner = FastDownward(chosen)
        self.planner = planner
        near = search_near_certain(planner.config) if self.config.near_certain else None
        self.near_planner = FastDownward(near) if near is not None else None
        if cost_planner is None and self.config.sets_costs:
            cost_planner = cost_aware_planner(planner.config)
        self.cost_planner = cost_planner
        self.progress = progress
        if self.config.translation not in TRANSLATIONS:
            raise ValueError(f"unknown translation {self.config.translation!r}")
        # Reuses a translation where a fresh one would be the same task, so plans stay as they were.
        self.translator = Translator(exact=True)
        self._changing = changing_clauses(task)
        self._unchanging = tuple(a for a in task.fluents if a not in task.changed)  # what implied clauses are over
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

    def _translate(self, kind: str, belief: Belief | LiteralBelief, rng: np.random.Generator) -> ClassicalTask | None:
        if kind == "implied":  # None where the belief implies no clause the task could use
            clauses = implied_clauses(belief, self._unchanging, max_literals=self.config.implied_literals)
            holding = belief.holding(self._changing) if (self.config.track_clauses and belief.worlds is not None) else None
            return k_translate(self.task, belief.known_true, belief.known_false, holding=holding,
                               implied=clauses) if clauses else None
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
        kinds = {"auto": ("k", "tagged", "implied"), "k": ("k", "implied"), "tagged": ("tagged",)}[self.config.translation]
        if belief.worlds is None:
            kinds = tuple(k for k in kinds if k != "tagged") or ("k",)  # no worlds to tag
        if self.config.implied_literals < 2:
            kinds = tuple(k for k in kinds if k != "implied")
        result = None
        for kind in kinds:
            if self.progress is not None:
                self.progress("translate", kind)
            plain = self._translate(kind, belief, rng)
            if plain is None:  # nothing implied to add: no other task to plan on
                if self.progress is not None:
                    self.progress("translated", kind)
                continue
            ctask = self._costed(plain, belief) if kind != "tagged" else plain
            if self.progress is not None:
                self.progress("translated", kind)
            planner = self.cost_planner if (self.cost_planner is not None and ctask is not plain) else self._planner_for(belief)
            result = planner.plan(ctask)
            calls.append(PlannerCall(kind, result.status.value, result.seconds,
                                     len(result.plan) if result.plan is not None else None, belief.world_count, reason))
            if result.solved:
                steps = [ctask.action_named(n) for n in result.plan]
                if self.config.sense_early:
                    steps = sense_early(ctask, steps)
                return [a.origin for a in steps], result
            if result.status not in (PlanStatus.UNSOLVABLE, PlanStatus.INCOMPLETE):
                break  # a timeout or crash is not a reason to try a bigger task
        return None, result

    def _planner_for(self, belief: Belief | LiteralBelief) -> FastDownward:
        """The planner for ``belief``: the A* where it has at most ``NEAR_CERTAIN`` worlds and
        ``near_planner`` is set, else ``planner``."""
        n = belief.world_count
        if self.near_planner is not None and 0 < n <= NEAR_CERTAIN:  # 0: the worlds are not counted
            return self.near_planner
        return self.planner

    # -- the mind the loop (bklva.agent.core) runs ------------------------------------------

    def start(self, seed: int | None = None) -> Turn:
        """The first turn of an episode; ``seed`` (default: the config's) seeds the tag samples."""
        self._rng = np.random.default_rng(self.config.seed if seed is None else seed)
        self.translator.clear()  # an episode's plans never depend on the episodes before it
        return Turn(self._initial_belief)

    @property
    def limits(self) -> Limits:
        return Limits(self.config.max_steps, self.config.max_planner_calls)

    def goal_known(self, belief) -> bool:
        return belief.knows(self.task.goal)

    def knows(self, belief, formula) -> bool:
        return belief.knows(formula)

    def plan(self, turn: Turn):
        calls: list[PlannerCall] = []
        plan, result = self._plan(turn.belief, self._rng, calls, turn.reason)
        status = result.status.value if result is not None else "no planner result"
        return plan, calls, status, turn

    def when_goal_known(self, turn: Turn):
        return None, "goal known to hold", turn

    def when_no_plan(self, turn: Turn, status: str):
        return None, f"no plan from the current belief ({status})", turn

    def known(self, turn: Turn, atom: Atom) -> bool | None:
        return turn.belief.value(atom)

    def on_the_way(self, turn: Turn, origin: Origin, rest: tuple) -> GroundAction | None:
        """A sensing action worth making before ``origin`` (``bklva.agent.lookahead``), or None:
        before a physical action, one that can show the plan lost (``sense_on_the_way``);
        before a planned observation, a more informative one that serves it (``choose_tests``)."""
        belief = turn.belief
        if belief.worlds is None:
            return None
        if origin.kind == "sense":
            if not self.config.choose_tests:
                return None
            best = most_informative(origin.action, belief.worlds, self._open_sensing(belief))
            return None if best is None else best[0]
        if not self.config.sense_on_the_way or not any(o.kind == "sense" for o in rest):
            return None  # no assumption left that an observation could show wrong
        best = worth_sensing([origin, *rest], belief.worlds, self._open_sensing(belief), self.config.sensing_cost)
        return None if best is None else best[0]

    def _open_sensing(self, belief) -> list[GroundAction]:
        """The sensing actions applicable now whose outcome the belief does not know."""
        return [s for s in self._sensing if belief.value(s.observe) is None and belief.knows(s.precondition)]

    def after_the_way(self, turn: Turn, observed: GroundAction, value, origin: Origin, rest: tuple) -> str | None:
        if origin.kind == "sense":
            return None  # the loop replans where the planned outcome became known otherwise
        fails = failure_points([origin, *rest], turn.belief.worlds)
        if sum(f is not None for f in fails) >= DECISIVE * len(fails):
            return f"{observed.observe} observed {str(value).lower()} on the way: the plan fails in most worlds left"
        return None

    def together(self, belief, action: GroundAction) -> tuple[GroundAction, ...] | None:
        """The sensing actions that observe as part of ``action`` (``Domain.sensing_groups``);
        None where the domain's actions sense nothing together."""
        if not self._together:
            return None
        return tuple(s for s in self._together.get(action.name, ()) if s is not action)

    def worth_together(self, belief, action: GroundAction) -> bool:
        return belief.value(action.observe) is None and belief.knows(action.precondition)

    def after_together(self, turn: Turn, action_name: str) -> str | None:
        """A reason to replan where the plan assumes an outcome the belief now knows to be otherwise."""
        for o in turn.plan or ():
            if o.kind == "sense" and turn.belief.value(o.action.observe) == (not o.value):
                return (f"{o.action.observe} observed {str(not o.value).lower()} with "
                        f"{action_name}, plan assumed {str(o.value).lower()}")
        return None

    def execute(self, env: ContingentWorld, act: Act) -> StepOutcome:
        return env.step(act.action)

    def absorb(self, turn: Turn, act: Act, outcome: StepOutcome) -> Absorbed:
        """The belief after ``act`` and the world's ``outcome``: progressed by an action, or
        conditioned on what a sensing action observed."""
        action, belief, n = act.action, turn.belief, len(turn.steps) + 1
        free = act.why == "free"
        if not outcome.legal:
            if free:  # the belief knew its precondition, so the world must allow it
                return Absorbed(belief, stop=Stop(False, "observation contradicts the belief: "
                                                  f"{action.name} senses together but is illegal in the world"))
            return Absorbed(belief, StepRecord(n, action.name, legal=False),
                            stop=Stop(False, f"illegal step: {action.name} is not applicable in the true world"))
        if action.observe is None:
            return Absorbed(belief.progress(action), StepRecord(n, action.name))
        value = bool(outcome.observation)
        expected = act.origin.value if act.why == "plan" else None
        record = StepRecord(n, action.name, expected=expected, sensed=str(action.observe), sensed_value=value,
                            free=free)
        try:
            after = belief.observe(action.observe, value)
        except BeliefError as exc:
            return Absorbed(belief, record, stop=Stop(False, f"observation contradicts the belief: {exc}"))
        replan = None
        if act.why == "plan" and value != act.origin.value:
            replan = f"{action.observe} observed {str(value).lower()}, plan assumed {str(act.origin.value).lower()}"
        return Absorbed(after, record, replan)

    def run(self, env: ContingentWorld, *, seed: int | None = None) -> Episode:
        """One episode against ``env`` (``bklva.agent.core.run``); ``seed`` (default: the
        config's) seeds the tag samples."""
        start = time.perf_counter()
        return core.run(self, env, self.start(seed), self.limits, start=start)


class StepOutcome(Protocol):
    """What the world answers to one step: whether it was legal and, for sensing, the value seen."""

    legal: bool
    observation: bool | None


class ContingentWorld(Protocol):
    """What the contingent agent runs against: one step of a ground action, its legality and,
    for a sensing action, the value it observed (``bklva.envs.contingent.ContingentSimulator``)."""

    def step(self, action: GroundAction) -> StepOutcome: ...
