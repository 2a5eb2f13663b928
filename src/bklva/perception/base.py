"""The perceiver interface: two questions asked of every observation."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from bklva.envs.base import Observation
from bklva.pddl.model import Atom


@dataclass(frozen=True)
class Detection:
    """An object the perceiver found: a proposed name, its type, a description and a world position."""

    name: str
    type: str
    description: str
    position: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Answer:
    """The perceiver's value for one question; ``None`` when it cannot tell.

    ``p_true`` is how much the answer should move the belief: the probability that the
    atom is true on the strength of this answer alone (a VLM's vote fraction or token
    probability). ``None`` means the perceiver gives no weight of its own, and the agent
    weighs the answer by the error rate it assumes for the perceiver.
    """

    atom: Atom
    value: bool | None
    explanation: str = ""
    p_true: float | None = None


class Perceiver(Protocol):
    """What the agent asks of every observation.

    A perceiver may also offer ``default_assumed_wrong`` (the error rate the agent should
    assume for its answers when the user does not say); the agent assumes 0.1 otherwise.
    """

    def detect(self, observation: Observation) -> tuple[Detection, ...]:
        """The objects in view."""

    def evaluate(self, observation: Observation, questions: Sequence[Atom]) -> tuple[Answer, ...]:
        """At least one answer per question, in question order; several answers to one question
        (one per view that shows it, say) are independent looks, and the belief adds them up."""
