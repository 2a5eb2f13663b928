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
    """The perceiver's value for one question; ``None`` when it cannot tell."""

    atom: Atom
    value: bool | None
    explanation: str = ""


class Perceiver(Protocol):
    def detect(self, observation: Observation) -> tuple[Detection, ...]:
        """The objects in view."""

    def evaluate(self, observation: Observation, questions: Sequence[Atom]) -> tuple[Answer, ...]:
        """One answer per question, in order."""
