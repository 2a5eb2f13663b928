"""bklva as a unified-planning engine: ``OneshotPlanner(name="bklva")`` for contingent problems.

For a ``ContingentProblem`` the engine returns a complete ``ContingentPlan``: bklva's
closed-loop policy expanded over every sensing outcome still possible in the belief
(``bklva.up.policy.expand_policy``). Each node is an action instance; a sensing action's
children are keyed by the observed value of its fluent (``{fluent: TRUE}`` / ``{fluent:
FALSE}``, only the values still possible), any other action's single child by ``{}``.
Execution ends where no child's observation holds: at a node without children, or after a
sensing action for an outcome that has no child (the goal is known there). For a classical ``Problem`` it
returns a ``SequentialPlan``.

Statuses: ``SOLVED_SATISFICING`` with the plan; ``UNSOLVABLE_INCOMPLETELY`` when some
branch has no plan (bklva's translations are incomplete, so this proves nothing);
``MEMOUT`` when the tree outgrows ``max_nodes`` or the planner-call limit (no plan, and
``log_messages`` and ``metrics["bklva_status"]`` say which limit); ``TIMEOUT`` past
``timeout`` (seconds, checked before each planner call; each Fast Downward call keeps its
own limit).

As UP's own engines do: ``satisfies(OptimalityGuarantee.SATISFICING)`` is True (and
``SOLVED_OPTIMALLY`` False), so ``OneshotPlanner(problem_kind=kind,
optimality_guarantee=SATISFICING)`` selects bklva for a contingent problem; ``get_credits()``
returns the engine's ``Credits``. A problem whose kind bklva does not support raises
``UnsupportedUPKind`` (a ``UPUsageError``, what UP's engines raise there, naming the
features) before any planning, or - with ``error_on_failed_checks=False`` UP's warning and
then, as with ``skip_checks=True``, ``UnsupportedUPFeature`` (a
``UPUnsupportedProblemTypeError``) once the conversion meets the feature. Both are bklva
errors too (``BklvaError``).

Engine parameters (``OneshotPlanner(name="bklva", params={...})``): ``max_nodes``
(default 20,000), ``max_planner_calls`` (5,000), ``translation`` (``auto``, ``k`` or
``tagged``), ``planner_alias`` (a Fast Downward alias; default None: the search ``bklva contingent`` runs).
"""

from __future__ import annotations

from typing import IO, Callable, Optional

import unified_planning as up
import unified_planning.model as upm
from unified_planning.engines import Credits, Engine, OptimalityGuarantee, PlanGenerationResult, PlanGenerationResultStatus
from unified_planning.engines.mixins import OneshotPlannerMixin
from unified_planning.model import ProblemKind
from unified_planning.model.problem_kind_versioning import LATEST_PROBLEM_KIND_VERSION
from unified_planning.plans import ActionInstance, ContingentPlan, ContingentPlanNode, SequentialPlan

from bklva.errors import BklvaError, did_you_mean
from bklva.pddl.ground import GroundAction, ground
from bklva.planners.fast_downward import FastDownwardConfig
from bklva.up.convert import SUPPORTED_FEATURES, UnsupportedUPKind, check_supported, from_up
from bklva.up.policy import CALL_LIMIT, NODE_LIMIT, SOLVED, TIMEOUT, PolicyConfig, PolicyTree, expand_policy

CREDITS = Credits(
    name="bklva",
    author="the bklva authors",
    contact="the bklva maintainers (see the package's README.md)",
    website="none published yet: the package's README.md and docs/unified-planning.md",
    license="MIT",
    short_description="Contingent planning by belief tracking and replanning with K-fluents and Fast Downward.",
    long_description=("bklva plans for a contingent problem by translating the belief into a classical problem "
                      "over K-fluents (what is known), solving it with Fast Downward, and replanning at each "
                      "observation; the engine returns the closed-loop policy expanded over every possible "
                      "sensing outcome as a ContingentPlan. Satisficing, not optimal."),
)

_FEATURE_GROUPS = {
    "ACTION_BASED": "problem_class", "CONTINGENT": "problem_class",
    "FLAT_TYPING": "typing", "HIERARCHICAL_TYPING": "typing",
    "CONDITIONAL_EFFECTS": "effects_kind", "FORALL_EFFECTS": "effects_kind",
}


def _supported_kind() -> ProblemKind:
    kind = ProblemKind(version=LATEST_PROBLEM_KIND_VERSION)
    for feature in SUPPORTED_FEATURES:
        group = _FEATURE_GROUPS.get(feature, "conditions_kind")
        getattr(kind, f"set_{group}")(feature)
    return kind


def action_instance(problem, action: GroundAction) -> ActionInstance:
    """The UP action instance of a bklva ground action of ``problem``."""
    return ActionInstance(problem.action(action.schema), tuple(problem.object(a) for a in action.args))


def observed_fluent(problem, action: GroundAction):
    """The ground UP fluent expression a bklva sensing action observes."""
    atom = action.observe
    return problem.fluent(atom.pred)(*(problem.object(a) for a in atom.args))


def to_contingent_plan(tree: PolicyTree, problem) -> ContingentPlan:
    """The UP ``ContingentPlan`` of a bklva policy tree over ``problem``'s actions and objects."""
    env = problem.environment
    if tree.root is None:
        return ContingentPlan(None, env)
    em = env.expression_manager
    root = ContingentPlanNode(action_instance(problem, tree.root.action))
    stack = [(tree.root, root)]
    while stack:
        node, unode = stack.pop()
        for key, child in node.children.items():
            if child is None:
                continue
            cnode = ContingentPlanNode(action_instance(problem, child.action))
            obs = {} if key is None else {observed_fluent(problem, node.action): em.Bool(key)}
            unode.add_child(obs, cnode)
            stack.append((child, cnode))
    return ContingentPlan(root, env)


def tree_metrics(tree: PolicyTree) -> dict[str, str]:
    return {"bklva_status": tree.status, "nodes": str(tree.nodes), "depth": str(tree.depth),
            "branches": str(tree.branches), "leaves": str(tree.leaves), "planner_calls": str(tree.planner_calls),
            "planning_seconds": f"{tree.planning_seconds:.3f}", "seconds": f"{tree.seconds:.3f}"}


class BklvaEngine(Engine, OneshotPlannerMixin):
    """The ``bklva`` engine of unified-planning (registered by ``import bklva.up``)."""

    def __init__(self, max_nodes: int = 20_000, max_planner_calls: int = 5_000, translation: str = "auto",
                 planner_alias: str | None = None, **unknown):
        if unknown:
            name = sorted(unknown)[0]
            known = ("max_nodes", "max_planner_calls", "translation", "planner_alias")
            raise BklvaError(f"the bklva engine has no parameter {name!r}{did_you_mean(name, known)}; "
                             f"its parameters: {', '.join(known)}")
        Engine.__init__(self)
        OneshotPlannerMixin.__init__(self)
        self.config = PolicyConfig(max_nodes=max_nodes, max_planner_calls=max_planner_calls, translation=translation)
        # None: bklva's default search (the one ``bklva contingent`` runs); else a Fast Downward alias.
        self.planner = None if planner_alias is None else FastDownwardConfig(alias=planner_alias)
        self.last_tree: PolicyTree | None = None

    @property
    def name(self) -> str:
        return "bklva"

    @staticmethod
    def supported_kind() -> ProblemKind:
        return _supported_kind()

    @staticmethod
    def supports(problem_kind: ProblemKind) -> bool:
        return problem_kind <= _supported_kind()

    @staticmethod
    def satisfies(optimality_guarantee) -> bool:
        # Satisficing, as up-fast-downward's satisficing engine: a satisficing search inside, and a
        # policy, not an optimum.
        return optimality_guarantee == OptimalityGuarantee.SATISFICING

    @staticmethod
    def get_credits(**kwargs) -> Credits:
        return CREDITS

    def solve(self, problem, heuristic=None, timeout=None, output_stream=None, warm_start_plan=None, **kwargs):
        # UP's check, with each unsupported feature named instead of UP's generic "cannot establish"
        # message; skip_checks and error_on_failed_checks=False leave it to UP (and the conversion).
        if not self.skip_checks and self.error_on_failed_checks:
            check_supported(problem, UnsupportedUPKind)
        return super().solve(problem, heuristic, timeout, output_stream, warm_start_plan, **kwargs)

    def _solve(self, problem: "up.model.AbstractProblem",
               heuristic: Optional[Callable[["up.model.state.State"], Optional[float]]] = None,
               timeout: Optional[float] = None, output_stream: Optional[IO[str]] = None,
               warm_start_plan=None) -> PlanGenerationResult:
        logs = []
        if heuristic is not None:
            logs.append(up.engines.LogMessage(up.engines.LogLevel.WARNING, "bklva ignores the given heuristic"))
        task = from_up(problem)
        tree = expand_policy(ground(task), config=self.config, planner=self.planner, timeout=timeout)
        self.last_tree = tree
        metrics = tree_metrics(tree)
        if tree.status != SOLVED:
            status = {NODE_LIMIT: PlanGenerationResultStatus.MEMOUT, CALL_LIMIT: PlanGenerationResultStatus.MEMOUT,
                      TIMEOUT: PlanGenerationResultStatus.TIMEOUT}.get(
                tree.status, PlanGenerationResultStatus.UNSOLVABLE_INCOMPLETELY)
            logs.append(up.engines.LogMessage(up.engines.LogLevel.ERROR, f"bklva: {tree.status}: {tree.reason}"))
            return PlanGenerationResult(status, None, self.name, metrics, logs)
        if isinstance(problem, upm.ContingentProblem):
            plan = to_contingent_plan(tree, problem)
        else:
            actions = []
            node = tree.root
            while node is not None:
                if node.action.observe is not None:
                    raise BklvaError(f"classical problem {problem.name!r} planned a sensing action")
                actions.append(action_instance(problem, node.action))
                node = node.children.get(None)
            plan = SequentialPlan(actions, problem.environment)
        return PlanGenerationResult(PlanGenerationResultStatus.SOLVED_SATISFICING, plan, self.name, metrics, logs)
