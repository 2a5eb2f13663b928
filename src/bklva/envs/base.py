"""What every environment gives the agent: observations, and the environment interface.

An environment is Gymnasium-shaped: ``reset(*, seed)`` returns the first
observation, ``step(action)`` executes one ground action and returns the next
observation with a ``StepInfo``. The agent sees only observations; the hidden
world stays inside the environment.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from bklva.pddl.model import Atom


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One camera's view at one step.

    ``segmentation`` holds, per pixel, an index into ``labels`` (``labels[0]`` is the
    background, ``""``). ``intrinsics`` is the 3x3 pinhole matrix; ``pose`` the 4x4
    camera-to-world transform in the OpenCV convention (x right, y down, z forward).
    ``depth`` is metric depth along the camera's z axis, in metres.
    """

    name: str
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32
    segmentation: np.ndarray  # (H, W) int32
    labels: tuple[str, ...]
    intrinsics: np.ndarray  # (3, 3) float64
    pose: np.ndarray  # (4, 4) float64

    def visible_objects(self, min_pixels: int = 20) -> frozenset[str]:
        """Objects covering at least ``min_pixels`` pixels of this view."""
        counts = np.bincount(self.segmentation.ravel(), minlength=len(self.labels))
        return frozenset(self.labels[i] for i in range(1, len(self.labels)) if counts[i] >= min_pixels)


@dataclass(frozen=True, eq=False)
class Observation:
    """What the robot receives after a step.

    ``cameras``: the views rendered from the robot's current viewpoint. ``facts``:
    what the robot knows of itself without looking (gripper empty, what it holds, what
    it can reach). ``ground_truth``: the true value of every atom the views show -
    visual predicates over visible objects, and a sensed predicate only in the
    observation of the sensing action that reveals it. Only the oracle perceiver reads
    ``ground_truth``; it never covers what the cameras cannot see.
    ``objects``: the type and description of each visible object (what a detector
    would name), keyed by object name.
    """

    cameras: tuple[CameraFrame, ...]
    facts: frozenset[Atom]
    ground_truth: Mapping[Atom, bool] = field(default_factory=dict)
    objects: Mapping[str, tuple[str, str]] = field(default_factory=dict)  # name -> (type, description)
    sensed: Atom | None = None  # the atom the step's sensing action looked at
    # The views show what visible containers hold (a fully observable scene): contents can be
    # asked about without an observation action. Says nothing of what they hold.
    shows_contents: bool = False
    # For an agent that names objects itself (a pointing detector, not the simulator's masks):
    # ``refer({name: Referent(type, position, held)})`` tells the environment which object each
    # of the agent's names refers to, by the position the agent holds for it, and returns the
    # robot's self-knowledge over those names. The next action's names are resolved the same
    # way (``bklva.envs.names``). None where the environment has only its own names.
    refer: Callable[[Mapping[str, Any]], frozenset[Atom]] | None = None

    def visible_objects(self, min_pixels: int = 20) -> frozenset[str]:
        out: set[str] = set()
        for cam in self.cameras:
            out |= cam.visible_objects(min_pixels)
        return frozenset(out)


@dataclass(frozen=True)
class StepInfo:
    legal: bool
    reason: str = ""  # why an illegal step was illegal


class Environment(Protocol):
    """The interface the agent runs against: simulated scenes, RISE datasets, robots."""

    def reset(self, *, seed: int | None = None) -> Observation: ...

    def step(self, action: str) -> tuple[Observation, StepInfo]: ...
