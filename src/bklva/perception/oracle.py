"""The oracle perceiver: what the rendered views truly show, optionally made unreliable.

Both read the environment's oracle channel (``bklva.observation.OracleChannel``), never the
observation: they say ``needs_oracle`` and the composition code hands them the channel
(``connect``). Detections are the objects visible in the simulator's segmentation masks,
located by back-projecting their masks' depth (``MaskDetector``: the simulator's masks and
names, for the oracle perceiver and for an explicit ``--detector oracle`` ablation only).
With another detector (``PointingDetector``) the oracle answers about the objects the agent
found and named itself: the environment keys its truth by the agent's names. Answers are
the true values the oracle view holds for what the views show, and unknown for everything
else.
A seeded noise model turns it into a stand-in for an imperfect VLM: each answer
is withheld with probability ``abstain`` and otherwise wrong with probability ``wrong``.
How the wrong answers fall is the error model (``NoiseModel``):

* the independent flip (the default): every answer is wrong or not afresh;
* *sticky* errors (``sticky``, a fraction of ``wrong``): an (atom, view) pair is wrong for good
  with probability ``wrong * sticky`` - asked again about the same image, the oracle gives the
  same wrong answer, as a model at temperature 0 does - and the other answers flip independently
  at the rate that keeps each answer wrong with probability ``wrong`` overall;
* *per-object bias* (``bias``): with this probability an object's property (a predicate and
  the object it is about) is misjudged from every view, on top of the rest;
* *confidence-correlated* errors (``confident``): every answer states a confidence
  (``Answer.p_true``): right answers ``CONFIDENT``, wrong answers ``CONFIDENT`` in this fraction of
  the cases and ``HEDGED`` in the others.

The sticky and bias draws are functions of the seed, the view and the atom (``_unit``), not of
the order of the questions, so they repeat whenever their image does.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bklva.errors import BklvaError
from bklva.limits import check_fields
from bklva.observation import Observation, OracleChannel, OracleView, views_of
from bklva.pddl.model import Atom
from bklva.perception.base import Answer, Detection, DetectsWith
from bklva.perception.geometry import mask_position
from bklva.tasks.world import ROBOT


CONFIDENT = 0.97  # the confidence a right answer (and a confident wrong one) states
HEDGED = 0.6  # the confidence a hedged wrong answer states


@dataclass(frozen=True)
class NoiseModel:
    """The oracle's noise: ``wrong`` and ``abstain`` rates, the error model (``sticky``, ``bias``,
    ``confident``: see the module), and the seed every draw derives from."""

    wrong: float = 0.0
    abstain: float = 0.0
    seed: int = 0
    sticky: float = 0.0
    bias: float = 0.0
    confident: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self, {"seed": "seed"})
        for name in ("wrong", "abstain", "sticky", "bias", "confident"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise BklvaError(f"noise {name} must be a probability in [0, 1], got {p}")

    @property
    def independent(self) -> bool:
        """Only the independent flip: no answer's error is tied to another's."""
        return not (self.sticky or self.bias)

    @property
    def flip(self) -> float:
        """The independent flip's rate beside the sticky errors: ``wrong`` overall per answer."""
        stuck = self.wrong * self.sticky
        return 0.0 if stuck >= 1.0 else (self.wrong - stuck) / (1.0 - stuck)

    def as_dict(self) -> dict:
        out = {"wrong": self.wrong, "abstain": self.abstain}
        out.update({k: getattr(self, k) for k in ("sticky", "bias", "confident") if getattr(self, k)})
        return out


def _unit(*parts) -> float:
    """A uniform draw in [0, 1) that is a function of ``parts`` only: the same view and atom, the same draw."""
    h = hashlib.sha256("\x1f".join(map(str, parts)).encode()).digest()
    return int.from_bytes(h[:8], "big") / 2.0 ** 64


class OracleReader:
    """Something that reads the oracle channel: ``connect(channel)`` hands it over, ``oracle`` reads its view."""

    needs_oracle = True
    _channel: OracleChannel | None = None

    def connect(self, channel: OracleChannel) -> None:
        self._channel = channel

    @property
    def oracle(self) -> OracleView:
        view = None if self._channel is None else self._channel.view
        if view is None:
            raise BklvaError(f"{type(self).__name__} reads the simulator's truth: connect it to the environment's "
                             f"oracle channel first (an environment with no simulator has none)")
        return view


class MaskDetector(OracleReader):
    """The simulator's segmentation masks as a detector: every object in view, by the world's own name."""

    own_names = False

    def __init__(self, min_pixels: int = 12):
        self.min_pixels = min_pixels
        self.last: dict = {}

    def detect(self, observation: Observation) -> tuple[Detection, ...]:
        view = self.oracle
        out = []
        for name, (typ, desc) in sorted(view.objects.items()):
            out.append(Detection(name, typ, desc, self._locate(observation, view, name)))
        return tuple(out)

    def _locate(self, observation: Observation, view: OracleView, name: str):
        best = None
        frames = {c.name: c for c in observation.cameras}
        for masks in view.masks:
            cam = frames.get(masks.camera)
            if cam is None or name not in masks.labels:
                continue
            mask = masks.segmentation == masks.labels.index(name)
            n = int(mask.sum())
            if n >= self.min_pixels and (best is None or n > best[0]):
                best = (n, cam, mask)
        if best is None:
            return None
        p = mask_position(best[1], best[2])
        return None if p is None else tuple(round(float(x), 3) for x in p)


class OraclePerceiver(OracleReader, DetectsWith):
    """True (optionally noisy) answers; detections from ``detector`` (default: the simulator's masks)."""

    def connect(self, channel: OracleChannel) -> None:
        super().connect(channel)
        if getattr(self.detector, "needs_oracle", False):
            self.detector.connect(channel)

    def __init__(self, noise: NoiseModel | None = None, min_pixels: int = 12, detector=None):
        self.noise = noise or NoiseModel()
        self.min_pixels = min_pixels
        self._rng = np.random.default_rng(self.noise.seed)
        self.detector = detector or MaskDetector(min_pixels)

    @property
    def accounting(self):
        """The pointing model's call counts, where detections come from a model (None otherwise)."""
        return getattr(self.detector, "accounting", None)

    @property
    def default_assumed_wrong(self) -> float:
        """The error rate the agent assumes by default: the oracle's true one (its noise is known)."""
        return self.noise.wrong

    @property
    def default_assumed_sticky(self) -> float:
        """The fraction of wrong answers the agent assumes repeat on the same image: the oracle's true one."""
        return self.noise.sticky

    def detect(self, observation: Observation) -> tuple[Detection, ...]:
        return self.detector.detect(observation)

    def evaluate(self, observation: Observation, questions: Sequence[Atom]) -> tuple[Answer, ...]:
        """One answer per question and per view that shows it.

        A fact the views show outright (a visual fact, or a content in a fully observable scene)
        seen by both the body and the hand camera is looked at twice, each look independently
        noisy; the fact the step's observation action reveals, and every fact when nothing is
        rendered, are looked at once. Questions the views do not show get one answer
        "cannot tell".
        """
        view = self.oracle
        out = []
        frames = {c.name: c for c in observation.cameras}
        whole = views_of(observation.cameras)
        # The agent's own names are not the masks' labels: one look each, then.
        shown = [] if self.own_names else [(m.camera, m.visible_objects(self.min_pixels)) for m in view.masks]
        for atom in questions:
            truth = view.ground_truth.get(atom)
            if truth is None:
                out.append(Answer(atom, None, "not shown by the views"))
                continue
            looks = [whole]
            if atom != observation.sensed and shown:
                objects = {a for a in atom.args if a != ROBOT}
                seen = [frames[c].view if c in frames else None for c, names in shown if objects <= names]
                looks = seen or [whole]
            for v in looks:
                out.append(self._answer(atom, truth, v))
        return tuple(out)

    def _answer(self, atom: Atom, truth: bool, view: str | None = None) -> Answer:
        noise = self.noise
        if noise.abstain and self._rng.random() < noise.abstain:
            return Answer(atom, None, "abstained (noise)", view=view)
        if noise.independent and not noise.confident:
            # The independent flip alone: the very draws of the recorded episodes.
            if noise.wrong and self._rng.random() < noise.wrong:
                return Answer(atom, not truth, "wrong answer (noise)", view=view)
            return Answer(atom, truth, "seen", view=view)
        why = None
        if noise.bias and _unit(noise.seed, "bias", atom.pred, _subject(atom)) < noise.bias:
            why = "wrong answer (noise: this object is misjudged from every view)"
        elif noise.sticky and view is not None and _unit(noise.seed, "sticky", view, atom) < noise.wrong * noise.sticky:
            why = "wrong answer (noise: sticky, the same from this image)"
        elif noise.wrong and self._rng.random() < (noise.flip if view is not None else noise.wrong):
            why = "wrong answer (noise)"
        value = truth if why is None else not truth
        p = None
        if noise.confident:
            c = CONFIDENT if why is None or self._rng.random() < noise.confident else HEDGED
            p = c if value else 1.0 - c
        return Answer(atom, value, why or "seen", p, view)


def _subject(atom: Atom) -> str:
    """The object an atom judges (its first argument that is not the robot)."""
    return next((a for a in atom.args if a != ROBOT), "")
