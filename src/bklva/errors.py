"""One exception family for everything bklva reports to its users.

Every error says what was expected and what was found; errors about files
carry the file and line so the command line can print ``file:line: message``.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class BklvaError(Exception):
    """Base class of every error bklva raises on purpose."""

    def __init__(self, message: str, *, path: str | None = None, line: int | None = None):
        super().__init__(message)
        self.message = message
        self.path = path
        self.line = line

    def __str__(self) -> str:
        where = ""
        if self.path is not None:
            where = f"{self.path}:{self.line}: " if self.line is not None else f"{self.path}: "
        return f"{where}{self.message}"


class PDDLSyntaxError(BklvaError):
    """The text is not well-formed PDDL (unbalanced parentheses, a misplaced keyword)."""


class PDDLSemanticError(BklvaError):
    """Well-formed PDDL that names an unknown predicate, type, object or variable."""


class UnsupportedFeatureError(BklvaError):
    """A PDDL construct bklva does not handle; it is rejected, never ignored."""


class BeliefError(BklvaError):
    """An inconsistent belief: a hidden world that contradicts the initial belief, an empty belief."""


class PlannerError(BklvaError):
    """The classical planner could not be run or crashed."""


class ModelError(BklvaError):
    """A foundation-model server could not be reached, refused us, or kept failing."""


class PerceptionError(BklvaError):
    """A perceiver gave something the belief cannot take (a probability outside [0, 1], NaN)."""


class ExecutionError(BklvaError):
    """An action could not be executed in the environment."""


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """Return a ' (did you mean X?)' hint for a misspelt name, or an empty string."""
    close = difflib.get_close_matches(name, sorted(set(candidates)), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""
