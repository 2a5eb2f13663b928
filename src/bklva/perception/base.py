"""The perceiver interface: two questions asked of every observation."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from bklva.observation import Observation, OracleChannel
from bklva.pddl.model import Atom


@dataclass(frozen=True)
class Sighting:
    """Where a detector saw an object in one image: the point it was given (pixels, column and row),
    the mask it grew there (its bounding box and a run-length code of the box, ``bklva.perception.masks``)."""

    camera: str
    u: float
    v: float
    label: str
    box: tuple[int, int, int, int] = (0, 0, 0, 0)  # column, row, width, height
    rle: tuple[int, ...] = ()


@dataclass(frozen=True)
class Detection:
    """An object the perceiver found: a proposed name, its type, a description and a world position.

    ``name`` is empty when the detector proposes none (a model finds objects, it does not know
    the world's names): the agent names the object itself. ``extent`` is a rough radius in
    metres; ``sightings`` say where in the images the object was pointed at and segmented.
    """

    name: str
    type: str
    description: str
    position: tuple[float, float, float] | None = None
    extent: float | None = None
    sightings: tuple[Sighting, ...] = ()
    # Every view of it is cut by the image edge: its position is off its centre, good enough to
    # match what the agent already knows, not to found a new object on.
    partial: bool = False


@dataclass(frozen=True)
class Answer:
    """The perceiver's value for one question; ``None`` when it cannot tell.

    ``p_true`` is how much the answer should move the belief: the probability that the
    atom is true on the strength of this answer alone (a VLM's vote fraction or token
    probability). ``None`` means the perceiver gives no weight of its own, and the agent
    weighs the answer by the error rate it assumes for the perceiver.

    ``view`` is the view id of the image the answer was read from (``CameraFrame.view``, or
    ``bklva.observation.views_of`` the frames read together); the belief fuses answers per
    distinct view, so a second answer from the same image is not counted as independent
    evidence. ``None``: no image to tell it by (nothing rendered), an independent look.
    """

    atom: Atom
    value: bool | None
    explanation: str = ""
    p_true: float | None = None
    view: str | None = None


class Perceiver(Protocol):
    """What the agent asks of every observation.

    A perceiver may also offer ``default_assumed_wrong`` (the error rate the agent should
    assume for its answers when the user does not say); the agent assumes 0.1 otherwise;
    ``own_names`` (true: its detections carry no names, so the agent names what it finds and
    declares the names to the environment, see ``NamingEnvironment.resolve``); ``last_detection``
    (a dict the step record shows: points, masks, failed calls); and ``needs_oracle`` with
    ``connect(channel)`` (it reads the simulator's truth: the composition code hands it the
    environment's ``OracleChannel``, and nothing else does).
    """

    def detect(self, observation: Observation) -> tuple[Detection, ...]:
        """The objects in view."""

    def evaluate(self, observation: Observation, questions: Sequence[Atom]) -> tuple[Answer, ...]:
        """At least one answer per question, in question order; several answers to one question
        (one per view that shows it, say) are looks the belief fuses per view (``Answer.view``)."""


class Detector(Protocol):
    """Finds the objects in an observation's images: the first half of a perceiver.

    ``own_names``: its detections carry no names (the agent chooses them, and the environment
    resolves them by position); false only for the simulator's masks. ``last`` describes the
    latest call for the episode record: points, masks, and why calls or points gave nothing.
    """

    own_names: bool

    def detect(self, observation: Observation) -> tuple[Detection, ...]: ...


class DetectsWith:
    """For perceivers that find objects with a ``detector`` (a ``Detector``): what the agent reads of it."""

    detector: Detector

    @property
    def own_names(self) -> bool:
        return bool(getattr(self.detector, "own_names", False))

    @property
    def last_detection(self) -> dict:
        return getattr(self.detector, "last", {})

    @property
    def needs_oracle(self) -> bool:
        """Whether the detector reads the simulator's masks (``MaskDetector``, an ablation)."""
        return bool(getattr(self.detector, "needs_oracle", False))

    def connect(self, channel: OracleChannel) -> None:
        if self.needs_oracle:
            self.detector.connect(channel)
