"""What the robot's belief holds about each object, and what one association pass returns.

An object a model detector found is not certain the moment one point lands on it: each
object carries the log-odds that it exists (``BeliefObject.existence``). A detection that
matches nothing known founds a *tentative* object at the detector's score, or at the stated
prior of ``ExistenceModel`` where the detector gives none; every later, distinct view that
should show it moves that value (``ExistenceModel.hit`` where it is seen, ``miss`` where it
is not). The planner acts only on objects whose existence passes the confidence threshold
(``bklva.belief.robot.RobotBelief.tentative``); one whose existence falls to the floor
(known not to exist at the same threshold) is dropped as a phantom.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from bklva.belief.evidence import check_probability, logit
from bklva.errors import BklvaError
from bklva.limits import OptionError, check_value


@dataclass(frozen=True)
class ExistenceModel:
    """How detections weigh as evidence that an object exists.

    ``prior``: P(a first detection, with no score of its own, is a real object).
    ``miss``: P(the detector misses a real object that a camera should see) - a miss there
    weighs ``log(miss / (1 - false))`` against it.
    ``false``: P(a view shows a detection at a place where nothing is) - a detection there
    again weighs ``log((1 - miss) / false)`` for it.
    ``prior=1`` is a detector that never points where nothing is: every detection is an
    object at once (the simulator's masks, or a pointer stated to make no false points).
    """

    prior: float = 0.8
    # A pointer misses more than its own rate says: the mask stage rejects a jittered point that
    # lands off a small object, and an object in a drawer hides behind its walls from some views
    # that the depth test still counts as showing it.
    miss: float = 0.25
    false: float = 0.1

    def __post_init__(self) -> None:
        check_probability(self.prior, "the existence prior")
        for name in ("miss", "false"):
            v = check_probability(getattr(self, name), f"the detector's {name} rate")
            if v >= 1.0:
                raise BklvaError(f"the detector's {name} rate must be below 1, got {v}")
        if self.prior <= 0.0:
            raise BklvaError("the existence prior must be above 0: a detection would never found an object")

    @property
    def certain(self) -> bool:
        return self.prior >= 1.0

    def founding(self, score: float | None = None, views: int = 1) -> float:
        """The log-odds of an object founded by one detection (``score``: the detector's own P that
        it is real), seen from ``views`` cameras at once (each one after the first is a hit)."""
        if self.certain:
            return math.inf
        p = self.prior if score is None else min(max(float(score), 1e-6), 1.0 - 1e-6)
        return logit(p) + max(0, views - 1) * self.hit

    @property
    def hit(self) -> float:
        """Log-odds one more distinct view that shows the object adds."""
        if self.false <= 0.0:
            return math.inf
        return math.log((1.0 - self.miss) / self.false)

    def hit_at(self, distance: float, near: float) -> float:
        """Log-odds a sighting ``distance`` metres from where the object is believed adds: ``hit``
        within ``near`` (the precision of a small object's place), less beyond it. A false point
        lands within a distance d with a probability that grows with the area d takes up, about
        (d / near)^2 times ``false``: a point somewhere else on a large face is weak evidence that a
        second body lies there (a false point on a table is not a scale)."""
        if self.false <= 0.0:
            return math.inf
        spread = max(1.0, distance / near) ** 2
        return math.log((1.0 - self.miss) / min(self.false * spread, 1.0 - self.miss))

    @property
    def against(self) -> float:
        """Log-odds one distinct view that should show the object, and does not, adds (negative)."""
        if self.miss <= 0.0:
            return -math.inf
        return math.log(self.miss / (1.0 - self.false))

    @classmethod
    def for_pointing(cls, miss: float, false_points: float) -> ExistenceModel:
        """What the agent assumes of a pointer stated to miss with probability ``miss`` and to make
        ``false_points`` false points per image: certain detections without false points; else the
        default prior and false rate, and the pointer's miss rate, at least the default's (objects
        are also missed for geometry: rejected masks, drawer walls, the image edge)."""
        if false_points <= 0:
            return CERTAIN
        return cls(prior=cls.prior, miss=max(float(miss), cls.miss), false=cls.false)


def parse_existence(spec: str, name: str = "--existence") -> ExistenceModel:
    """``prior=0.8,miss=0.25,false=0.1`` (each key optional, the others the defaults) as an
    ``ExistenceModel``; each rate is checked against ``bklva.limits.RANGES`` (``existence_*``)."""
    given: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in (spec or "").split(","))):
        k, eq, v = (x.strip() for x in part.partition("="))
        if not eq or k not in ("prior", "miss", "false"):
            raise OptionError(f"{name}: {part!r} is not KEY=VALUE with KEY one of prior, miss, false")
        if k in given:
            raise OptionError(f"{name}: {k} is given twice")
        try:
            given[k] = float(v)
        except ValueError:
            raise OptionError(f"{name}: {k}={v!r} is not a number") from None
        check_value(f"existence_{k}", given[k], f"{name} {k}")
    if not given:
        raise OptionError(f"{name} needs at least one of prior=P, miss=P, false=P")
    return ExistenceModel(**given)


CERTAIN = ExistenceModel(prior=1.0)  # every detection is an object (the simulator's masks)
DEFAULT_EXISTENCE = ExistenceModel()  # a model detector whose error rates nobody stated


@dataclass(frozen=True)
class BeliefObject:
    """An object the agent believes exists: its type, description and position where known."""

    name: str
    type: str
    description: str
    position: tuple[float, float, float] | None = None
    discovered_at: int = 0
    # Association's bookkeeping for objects the agent found itself (``bklva.belief.association``):
    # a rough radius, how often it was seen and missed where it should have been visible, and
    # whether the position is predicted (where the agent put it) rather than measured.
    extent: float | None = None
    sightings: int = 0
    misses: int = 0
    predicted: bool = False
    # The views whose misses counted ('|' between them; the last one only where existence is
    # certain): the same images again are no new evidence, whatever came between.
    missed_view: str = ""
    # The log-odds that it exists (``ExistenceModel``); infinite: certain.
    existence: float = math.inf
    seen_view: str = ""  # the views whose sightings counted as evidence ('|' between them)
    looked_at: int = 0  # looks at its position while it was tentative (bounded by the agent)
    # Known to exist once (its existence passed the threshold): it stays known, and in the tasks
    # the planner sees, until its existence falls to the floor and it is dropped (no flicker
    # in and out of the plan between two views).
    confirmed: bool = True
    # An object the agent put down (``predicted``) seen once near where it was put: (x, y, z, view).
    # With a detector that makes false points it takes that place only when another view agrees.
    candidate: tuple = ()


@dataclass(frozen=True)
class Association:
    """The objects after one association pass, and which detection became which object."""

    objects: tuple[BeliefObject, ...]
    alias: Mapping[str, str]  # detection name -> belief object name
    new: tuple[str, ...]
    visible: tuple[str, ...]
    decisions: tuple[dict, ...] = ()  # what association did with each detection and object (own names)
    dropped: tuple[str, ...] = ()  # objects given up as false detections
    why_dropped: Mapping[str, str] | None = None  # object -> why it was dropped
