"""Check a finished run without trusting the agent or the planner.

The executed actions are replayed against the hidden world (every
precondition must hold there, every sensing value must be the true one, the
goal must hold at the end) and through a belief rebuilt from the initial one
(the goal must be known at the end).
"""

from __future__ import annotations

from dataclasses import dataclass

from bklva.belief.state import initial_belief
from bklva.pddl.ground import GroundTask, applicable, apply, holds
from bklva.pddl.model import Atom


@dataclass(frozen=True)
class Verdict:
    ok: bool
    problem: str = ""


def verify_run(task: GroundTask, hidden_atoms: frozenset[Atom], steps, *, initial=None) -> Verdict:
    """``steps``: objects with ``action`` (ground PDDL text) and, for sensing, ``value``.

    ``initial``: the initial belief of ``task`` when the caller has it already (it is
    immutable, so one serves every run); built here otherwise.
    """
    state = task.initial_state(hidden_atoms)
    belief = initial if initial is not None else initial_belief(task)
    for i, step in enumerate(steps, 1):
        action = task.by_name.get(step.action)
        if action is None:
            return Verdict(False, f"step {i}: {step.action} is not a ground action of the domain")
        if not applicable(action, state):
            return Verdict(False, f"step {i}: {step.action} is illegal in the hidden world")
        if action.observe is not None:
            truth = action.observe in state
            if step.value is None or bool(step.value) != truth:
                return Verdict(False, f"step {i}: {step.action} returned {step.value}, the hidden world says {truth}")
            belief = belief.observe(action.observe, truth)
        else:
            state = apply(action, state)
            belief = belief.progress(action)
    if not holds(task.goal, state):
        return Verdict(False, "the goal does not hold in the hidden world at the end")
    if not belief.knows(task.goal):
        return Verdict(False, "the goal is not known in the belief at the end")
    return Verdict(True)
