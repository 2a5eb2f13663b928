"""bklva for unified-planning users (needs the ``up`` extra: ``pip install 'bklva[up]'``).

``import bklva.up`` registers bklva as the UP engine ``bklva``, so
``OneshotPlanner(name="bklva")`` (or ``OneshotPlanner(problem_kind=problem.kind)``) solves
a ``ContingentProblem`` with a complete ``ContingentPlan`` (``bklva.up.engine``).
Also here: ``from_up``/``to_up`` (``bklva.up.convert``), ``UPClosedLoop`` (the next action
given the observations so far) and ``expand_policy`` (the plan tree of a bklva task).
"""

from __future__ import annotations

try:
    from unified_planning.environment import get_environment
except ImportError as exc:  # the optional extra is missing: say how to get it
    raise ImportError("bklva.up needs unified-planning 1.3: pip install 'bklva[up]'") from exc

from bklva.up.closed_loop import UPClosedLoop
from bklva.up.convert import UnsupportedUPFeature, UnsupportedUPKind, from_up, to_up
from bklva.up.engine import BklvaEngine, to_contingent_plan
from bklva.up.policy import ClosedLoop, PolicyConfig, PolicyTree, expand_policy


def register(environment=None) -> None:
    """Register the ``bklva`` engine in UP's factory (idempotent; importing this package does it)."""
    factory = (environment or get_environment()).factory
    if "bklva" not in factory.engines:
        factory.add_engine("bklva", "bklva.up.engine", "BklvaEngine")


register()

__all__ = ["BklvaEngine", "ClosedLoop", "PolicyConfig", "PolicyTree", "UPClosedLoop", "UnsupportedUPFeature",
           "UnsupportedUPKind", "expand_policy", "from_up", "register", "to_contingent_plan", "to_up"]
