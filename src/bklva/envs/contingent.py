"""The closed-loop simulator of a contingent PDDL problem.

It holds one hidden world and steps it with the domain's own dynamics; the
agent only ever receives observations (the value a sensing action returns).
"""

from __future__ import annotations

from dataclasses import dataclass

from bklva.pddl.ground import GroundAction, GroundTask, applicable, apply, holds
from bklva.pddl.model import Atom


@dataclass(frozen=True)
class StepOutcome:
    """What the agent learns from one step: whether it was legal and, for sensing, the value seen."""

    legal: bool
    observation: bool | None = None


class ContingentSimulator:
    """``reset()`` / ``step(action)``; the true state is private to the simulator."""

    def __init__(self, task: GroundTask, hidden_atoms: frozenset[Atom]):
        self._task = task
        self._initial = task.initial_state(hidden_atoms)
        self._state = self._initial

    def reset(self) -> None:
        self._state = self._initial

    def step(self, action: GroundAction) -> StepOutcome:
        if not applicable(action, self._state):
            return StepOutcome(False)
        if action.observe is not None:
            return StepOutcome(True, action.observe in self._state)
        self._state = apply(action, self._state)
        return StepOutcome(True)

    def goal_reached(self) -> bool:
        """For the evaluation only: whether the goal holds in the true world now."""
        return holds(self._task.goal, self._state)
