"""A complete contingent plan from bklva's closed-loop agent: its policy expanded over every outcome.

bklva plans online: it plans over the belief, acts, senses and replans when an observation
contradicts what the plan assumed (``bklva.agent.contingent``). An offline contingent
planner answers with a plan *tree* instead. ``expand_policy`` builds that tree by running
the same loop over every sensing outcome still possible in the belief: at a sensing action
whose atom the belief does not know, both outcomes get a branch; the branch whose value the
plan assumed keeps the plan, the other replans from its own belief. A leaf is a belief in
which the goal is known. ``ClosedLoop`` is the same loop for one run, one step at a time.

The loop is bklva's: K-translation of the belief's known literals first, the world-tagged
translation where the K-translation finds no plan, Fast Downward for both, the execution
monitor that replans when a planned action's precondition is not known. It is written here
on the agent's public parts (``Translator``, ``FastDownward``, the beliefs) rather than
by calling ``ContingentAgent``, whose loop executes against one hidden world.

Bounds: ``max_nodes`` (action nodes in the tree), ``max_planner_calls`` and an optional
``deadline``; hitting one gives a tree with ``status`` naming it and no claim of completeness.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from bklva.belief.state import DEFAULT_MAX_WORLDS, Belief, LiteralBelief, initial_belief
from bklva.compile.classical import Origin
from bklva.compile.incremental import Translator
from bklva.errors import BeliefError, BklvaError
from bklva.pddl.ground import GroundAction, GroundTask
from bklva.pddl.model import Atom
from bklva.planners.fast_downward import FastDownward, FastDownwardConfig, PlanStatus

TRANSLATIONS = ("auto", "k", "tagged")

SOLVED = "solved"
NODE_LIMIT = "node-limit"
CALL_LIMIT = "planner-call-limit"
TIMEOUT = "timeout"
NO_PLAN = "no-plan"


@dataclass(frozen=True)
class PolicyConfig:
    """``max_nodes`` bounds the tree's action nodes; the rest as in ``AgentConfig``."""

    max_nodes: int = 20_000
    max_planner_calls: int = 5_000
    translation: str = "auto"
    tagged_max_worlds: int = 96
    max_worlds: int = DEFAULT_MAX_WORLDS
    seed: int = 0

    def __post_init__(self) -> None:
        if self.translation not in TRANSLATIONS:
            raise BklvaError(f"unknown translation {self.translation!r}; use one of {', '.join(TRANSLATIONS)}")
        for name in ("max_nodes", "max_planner_calls", "tagged_max_worlds", "max_worlds"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise BklvaError(f"{name} must be a positive integer, got {v!r}")


@dataclass
class PolicyNode:
    """One action of the tree. ``children``: for a sensing action, the node after each observed
    value (``True``/``False``; only the values still possible); for any other action, ``None`` ->
    the next node. A child ``None`` is a leaf: the goal is known there."""

    action: GroundAction
    children: dict = field(default_factory=dict)
    expected: bool | None = None  # the value the plan in force assumed (sensing actions)

    @property
    def observes(self) -> Atom | None:
        return self.action.observe


@dataclass
class PolicyTree:
    root: PolicyNode | None  # None: the goal is known initially (an empty plan), or no tree
    status: str  # solved | node-limit | planner-call-limit | timeout | no-plan
    reason: str
    nodes: int = 0
    depth: int = 0  # the most actions on one branch
    branches: int = 0  # sensing nodes with two outcomes
    leaves: int = 0  # goal-known leaves (one per branch of the tree)
    planner_calls: int = 0
    planning_seconds: float = 0.0
    seconds: float = 0.0

    @property
    def solved(self) -> bool:
        return self.status == SOLVED


class _Stop(Exception):
    def __init__(self, status: str, reason: str):
        super().__init__(reason)
        self.status = status
        self.reason = reason


class _Loop:
    """The agent's decisions: plan over a belief, pick the next executable action."""

    def __init__(self, task: GroundTask, planner: FastDownward, config: PolicyConfig, deadline: float | None):
        self.task = task
        self.planner = planner
        self.config = config
        self.deadline = deadline
        self.translator = Translator(exact=True)
        self.rng = np.random.default_rng(config.seed)
        self.calls = 0
        self.planning_seconds = 0.0

    def plan(self, belief, reason: str) -> list[Origin]:
        if self.calls >= self.config.max_planner_calls:
            raise _Stop(CALL_LIMIT, f"planner call limit ({self.config.max_planner_calls}) reached")
        if self.deadline is not None and time.perf_counter() > self.deadline:
            raise _Stop(TIMEOUT, "time limit reached")
        kinds = {"auto": ("k", "tagged"), "k": ("k",), "tagged": ("tagged",)}[self.config.translation]
        if belief.worlds is None:
            kinds = ("k",)
        result = None
        for kind in kinds:
            if kind == "k":
                ctask = self.translator.k(self.task, belief.known_true, belief.known_false)
            else:
                worlds = belief.worlds
                if len(worlds) > self.config.tagged_max_worlds:
                    idx = sorted(self.rng.choice(len(worlds), self.config.tagged_max_worlds, replace=False))
                    worlds = tuple(worlds[i] for i in idx)
                ctask = self.translator.tagged(self.task, worlds)
            result = self.planner.plan(ctask)
            self.calls += 1
            self.planning_seconds += result.seconds
            if result.solved:
                return [ctask.action_named(n).origin for n in result.plan]
            if result.status not in (PlanStatus.UNSOLVABLE, PlanStatus.INCOMPLETE):
                break
        status = result.status.value if result is not None else "no planner result"
        raise _Stop(NO_PLAN, f"no plan from a belief of {len(belief) or 'unenumerated'} worlds ({status}; {reason})")

    def next(self, belief, plan: list[Origin] | None, reason: str) -> tuple[Origin | None, list[Origin] | None]:
        """The next real action from ``belief`` under ``plan`` (replanning as the agent does); None at the goal."""
        stuck = 0
        while True:
            if belief.knows(self.task.goal):
                return None, plan
            if not plan:
                plan = self.plan(belief, reason)
                if not any(o.executes for o in plan):
                    raise _Stop(NO_PLAN, "the plan holds no executable action but the goal is not known")
            origin = plan.pop(0)
            if not origin.executes:
                continue
            if not belief.knows(origin.action.precondition):
                stuck += 1
                if stuck > 3:
                    raise _Stop(NO_PLAN, f"{origin.action.name} is planned but its precondition is not known")
                plan, reason = None, f"precondition of {origin.action.name} not known"
                continue
            return origin, plan


def _possible(belief, atom: Atom) -> tuple[bool, ...]:
    v = belief.value(atom)
    return (True, False) if v is None else (v,)


def expand_policy(task: GroundTask, *, config: PolicyConfig | None = None,
                  planner: FastDownwardConfig | None = None, timeout: float | None = None) -> PolicyTree:
    """The closed-loop policy of ``task`` expanded over every outcome (see the module docstring)."""
    cfg = config or PolicyConfig()
    start = time.perf_counter()
    loop = _Loop(task, FastDownward(planner), cfg, None if timeout is None else start + timeout)
    belief = initial_belief(task, cfg.max_worlds)
    tree = PolicyTree(None, SOLVED, "goal known in every branch")
    holder = PolicyNode(GroundAction("<root>", (), None, (), None))
    # Depth-first; each item: (parent, key, belief, plan, reason, depth).
    stack: list = [(holder, None, belief, None, "initial plan", 0)]
    try:
        while stack:
            parent, key, belief, plan, reason, depth = stack.pop()
            origin, plan = loop.next(belief, plan, reason)
            if origin is None:
                parent.children[key] = None
                tree.leaves += 1
                tree.depth = max(tree.depth, depth)
                continue
            if tree.nodes >= cfg.max_nodes:
                raise _Stop(NODE_LIMIT, f"node limit ({cfg.max_nodes}) reached")
            action = origin.action
            node = PolicyNode(action, expected=origin.value if action.observe is not None else None)
            parent.children[key] = node
            tree.nodes += 1
            if action.observe is None:
                stack.append((node, None, belief.progress(action), plan, "", depth + 1))
                continue
            values = _possible(belief, action.observe)
            if len(values) == 2:
                tree.branches += 1
            for value in reversed(values):  # True explored first
                try:
                    after = belief.observe(action.observe, value)
                except BeliefError:
                    continue
                keep = value == origin.value
                why = "" if keep else (f"{action.observe} observed {str(value).lower()}, "
                                       f"plan assumed {str(origin.value).lower()}")
                stack.append((node, value, after, list(plan) if keep and plan else None, why, depth + 1))
    except _Stop as stop:
        tree.status, tree.reason = stop.status, stop.reason
    tree.root = holder.children.get(None)
    tree.planner_calls = loop.calls
    tree.planning_seconds = loop.planning_seconds
    tree.seconds = time.perf_counter() - start
    return tree


def iter_paths(tree: PolicyTree):
    """Every root-to-leaf path: a list of (node, observed value or None) pairs."""
    if tree.root is None:
        yield []
        return
    stack = [(tree.root, [])]
    while stack:
        node, path = stack.pop()
        for key, child in node.children.items():
            step = path + [(node, key)]
            if child is None:
                yield step
            else:
                stack.append((child, step))


class ClosedLoop:
    """bklva's agent one step at a time over a ground task: ``next_action(observation)``.

    Call ``next_action()`` for the first action; after executing it, call
    ``next_action(value)`` with what a sensing action observed (``True``/``False``), or with no
    argument after any other action. It returns the next ground action, or None once the goal
    is known.
    """

    def __init__(self, task: GroundTask, *, config: PolicyConfig | None = None,
                 planner: FastDownwardConfig | None = None):
        self.task = task
        cfg = config or PolicyConfig()
        self._loop = _Loop(task, FastDownward(planner), cfg, None)
        self.belief: Belief | LiteralBelief = initial_belief(task, cfg.max_worlds)
        self._plan: list[Origin] | None = None
        self._reason = "initial plan"
        self._pending: Origin | None = None
        self.done = False

    def next_action(self, observation: bool | None = None) -> GroundAction | None:
        pending = self._pending
        if pending is not None:
            action = pending.action
            if action.observe is None:
                if observation is not None:
                    raise BklvaError(f"{action.name} observes nothing; got the observation {observation!r}")
                self.belief = self.belief.progress(action)
            else:
                if not isinstance(observation, bool):
                    raise BklvaError(f"{action.name} observes {action.observe}: give its value (True or False), "
                                     f"got {observation!r}")
                self.belief = self.belief.observe(action.observe, observation)  # BeliefError on a contradiction
                if observation != pending.value:
                    self._plan = None
                    self._reason = (f"{action.observe} observed {str(observation).lower()}, "
                                    f"plan assumed {str(pending.value).lower()}")
        elif observation is not None:
            raise BklvaError("no action was given yet, so there is nothing to observe")
        try:
            origin, self._plan = self._loop.next(self.belief, self._plan, self._reason)
        except _Stop as stop:
            raise BklvaError(f"no next action: {stop.reason}") from None
        self._reason = ""
        self._pending = origin
        self.done = origin is None
        return None if origin is None else origin.action
