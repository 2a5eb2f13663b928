"""What a robot gives the agent: camera frames, its knowledge of itself, and the environment protocols.

An environment is Gymnasium-shaped: ``reset(*, seed)`` returns the first ``Observation``,
``step(action)`` executes one ground action and returns the next with a ``StepInfo``. An
observation holds only what a real robot gives: images, depth, intrinsics and pose per camera,
and proprioception (``facts``). The hidden world stays inside the environment, and nothing the
agent receives refers back to it.

Two further channels exist, each reached only through the environment's own methods:

* ``NamingEnvironment.resolve``: an agent that names the objects it finds declares its names
  with the position it holds for each (``Referent``); the environment binds them to what is
  there and returns the robot's self-knowledge over those names.
* ``OracleEnvironment.oracle_channel``: for the oracle ablation only, an ``OracleChannel`` whose
  ``view`` (an ``OracleView``: the simulator's segmentation, the true value of what the views
  show, the visible objects) the environment replaces at every reset and step. It is handed
  only to perceivers that say ``needs_oracle`` (their ``connect(channel)``); the channel holds
  the current view and nothing else - no environment, world or hidden state.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from bklva.pddl.model import Atom


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One camera's view at one step, as a real camera gives it.

    ``intrinsics`` is the 3x3 pinhole matrix; ``pose`` the 4x4 camera-to-world transform in
    the OpenCV convention (x right, y down, z forward). ``depth`` is metric depth along the
    camera's z axis, in metres (zeros where a camera has none).
    """

    name: str
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32
    intrinsics: np.ndarray  # (3, 3) float64
    pose: np.ndarray  # (4, 4) float64

    @property
    def view(self) -> str:
        """This frame's view id: the camera, its pose (to the millimetre) and the image's pixels.

        Two frames with one id are the same image from the same place: a perceiver asked about
        both reads the same evidence twice (``bklva.belief.evidence``, fusion per view)."""
        cached = self.__dict__.get("_view")
        if cached is None:
            h = hashlib.sha1(self.name.encode())
            h.update((np.round(np.asarray(self.pose, dtype=np.float64), 3) + 0.0).tobytes())  # + 0.0: no -0.0
            rgb = np.ascontiguousarray(np.asarray(self.rgb))
            h.update(str(rgb.shape).encode())
            h.update(rgb.tobytes())
            cached = h.hexdigest()[:16]
            object.__setattr__(self, "_view", cached)
        return cached


def views_of(frames: Sequence[CameraFrame]) -> str | None:
    """One id for what several frames show together (None: no frames, so no image to tell views by)."""
    if not frames:
        return None
    if len(frames) == 1:
        return frames[0].view
    return hashlib.sha1("+".join(f.view for f in frames).encode()).hexdigest()[:16]


@dataclass(frozen=True, eq=False)
class Observation:
    """What the robot receives after a step.

    ``cameras``: the views from the robot's current viewpoint. ``facts``: what the robot knows
    of itself without looking (gripper empty, what it holds, what it can reach), in the
    agent's names once it has declared them. ``sensed``: the atom the step's own sensing
    action looked at (its value is for the perceiver to find in the images). ``shows_contents``:
    the views show what visible containers hold (a fully observable scene), so contents can be
    asked about without an observation action; it says nothing of what they hold.
    """

    cameras: tuple[CameraFrame, ...]
    facts: frozenset[Atom]
    sensed: Atom | None = None
    shows_contents: bool = False


@dataclass(frozen=True)
class StepInfo:
    legal: bool
    reason: str = ""  # why an illegal step was illegal
    note: str = ""  # what the environment says of a legal step (a look that could only repeat its images)


@dataclass(frozen=True)
class Referent:
    """What the agent holds about one object it named: its type, where it is, whether it is in the hand."""

    type: str
    position: tuple[float, float, float] | None = None
    held: bool = False
    on: str | None = None  # for a predicted position: the agent's name of what it put the object on or in


# -- the oracle channel ----------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Masks:
    """The simulator's segmentation of one view: per pixel an index into ``labels``.

    ``labels[0]`` is the background, ``""``; a label names only what the view shows (a part
    with no pixel in it, such as the content of a cup seen from the side, is ``""`` there:
    see ``shown_labels``).
    """

    camera: str
    segmentation: np.ndarray  # (H, W) int32
    labels: tuple[str, ...]

    def visible_objects(self, min_pixels: int = 20) -> frozenset[str]:
        """Labels covering at least ``min_pixels`` pixels of this view."""
        counts = np.bincount(self.segmentation.ravel(), minlength=len(self.labels))
        return frozenset(self.labels[i] for i in range(1, len(self.labels))
                         if self.labels[i] and counts[i] >= min_pixels)


def shown_labels(segmentation: np.ndarray, labels: tuple[str, ...]) -> tuple[str, ...]:
    """``labels`` with every label that has no pixel in ``segmentation`` blanked (indices kept)."""
    counts = np.bincount(np.asarray(segmentation).ravel(), minlength=len(labels)) if np.size(segmentation) else \
        np.zeros(len(labels), dtype=int)
    return tuple(n if i == 0 or counts[i] > 0 else "" for i, n in enumerate(labels))


@dataclass(frozen=True, eq=False)
class OracleView:
    """What the simulator knows of one observation, for the oracle ablation only.

    ``masks``: the segmentation of each view. ``ground_truth``: the true value of every atom the
    views show (visual predicates over visible objects, the step's sensed atom, contents in a
    fully observable scene), keyed in the agent's names once it has declared them.
    ``objects``: the type and description of each visible object, by the world's name.
    """

    masks: tuple[Masks, ...] = ()
    ground_truth: Mapping[Atom, bool] = field(default_factory=dict)
    objects: Mapping[str, tuple[str, str]] = field(default_factory=dict)

    def visible_objects(self, min_pixels: int = 20) -> frozenset[str]:
        out: set[str] = set()
        for m in self.masks:
            out |= m.visible_objects(min_pixels)
        return frozenset(out)


class OracleChannel:
    """The current ``OracleView`` of an environment (None before its first reset, and on a robot)."""

    __slots__ = ("_view",)

    def __init__(self) -> None:
        self._view: OracleView | None = None

    @property
    def view(self) -> OracleView | None:
        return self._view

    def update(self, view: OracleView | None) -> None:
        """Replace the view (the environment's side: at every reset, step and name declaration)."""
        self._view = view


# -- the environment protocols -----------------------------------------------------------------


@runtime_checkable
class Environment(Protocol):
    """The interface the agent runs against: simulated scenes, RISE datasets, robots."""

    def reset(self, *, seed: int | None = None) -> Observation: ...

    def step(self, action: str) -> tuple[Observation, StepInfo]: ...


@runtime_checkable
class NamingEnvironment(Environment, Protocol):
    """An environment that understands the agent's own names for the objects it found."""

    def resolve(self, referents: Mapping[str, Referent]) -> frozenset[Atom]:
        """Bind the agent's names by their positions; the robot's self-knowledge over them. The
        next actions' names are resolved with this declaration."""
        ...


@runtime_checkable
class OracleEnvironment(Environment, Protocol):
    """An environment with a simulator's truth for the oracle ablation."""

    def oracle_channel(self) -> OracleChannel: ...
