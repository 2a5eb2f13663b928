"""One noise specification: every way bklva's simulated perception can err, in one string.

``bklva run --noise SPEC`` and ``bklva eval --noise SPEC`` read it once, here, and every part
of the episode takes its share:

* the scripted pointing server (``bklva.envs.pointing_server``): ``jitter`` (pixels, the radius
  of a disc each point moves in), ``miss`` (the probability an object gets no point in an
  image), ``false`` (false points per image, each under a random label), ``bias`` (also: the
  probability that an object is missed in every image, whatever the view). Any of these keys,
  even at 0, makes the bklva agent point through the scripted server instead of taking the
  simulator's masks;
* the oracle perceiver (``bklva.perception.oracle``): ``wrong`` (the probability an answer is
  wrong), ``abstain`` (that it is withheld), ``sticky`` (the fraction of the wrong answers that
  repeat whenever the same object is seen from the same view, as a model at temperature 0
  repeats itself on the same image), ``bias`` (the probability that an object's property is
  misjudged from every view), ``confident`` (the fraction of the wrong answers stated with high
  confidence; the others come hedged, and every right answer comes confident);
* the baselines' object list: ``miss`` and ``false`` leave objects out of it and add phantoms.

In ``bklva eval``, ``--noise-wrong P,...`` may sweep the wrong-answer rate of a specification
that names no ``wrong`` (one cell per rate, the rest of the specification in each).

``seed=N`` shifts every draw (default 0; the episode's seed is always mixed in). Every
draw is a function of the seed, the image or view and the object, so an episode is the same
however often it is run. Example: ``jitter=10,miss=0.1,false=1,wrong=0.1,sticky=0.1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from bklva.errors import BklvaError
from bklva.perception.oracle import NoiseModel

POINTING_KEYS = ("jitter", "miss", "false")
_INT_KEYS = ("false", "seed")
_RATES = ("miss", "wrong", "abstain", "sticky", "bias", "confident")
KEYS = ("jitter", "miss", "false", "wrong", "abstain", "sticky", "bias", "confident", "seed")


class NoiseSpecError(BklvaError):
    """A noise specification that does not parse, or a value out of its range."""


@dataclass(frozen=True)
class NoiseSpec:
    """The parsed specification; ``given`` lists the keys the text named (pointing keys among them
    turn the scripted pointing server on)."""

    jitter: float = 0.0
    miss: float = 0.0
    false: int = 0
    wrong: float = 0.0
    abstain: float = 0.0
    sticky: float = 0.0
    bias: float = 0.0
    confident: float = 0.0
    seed: int = 0
    given: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in _RATES:
            _rate(name, getattr(self, name))
        if isinstance(self.jitter, bool) or not (isinstance(self.jitter, (int, float)) and math.isfinite(self.jitter)
                                                 and self.jitter >= 0):
            raise NoiseSpecError(f"--noise: jitter must be a number of pixels >= 0, got {self.jitter!r}")
        for name in _INT_KEYS:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or (name == "false" and v < 0):
                raise NoiseSpecError(f"--noise: {name} must be a whole number{' >= 0' if name == 'false' else ''}, "
                                     f"got {v!r}")
        if self.false > 1000:
            raise NoiseSpecError(f"--noise: at most 1000 false points per image, got {self.false}")

    @classmethod
    def parse(cls, text: str | None) -> NoiseSpec:
        """``KEY=VALUE,...`` with KEY among ``KEYS`` (each at most once); empty: no noise."""
        if text is None:
            return cls()
        if not isinstance(text, str):
            raise NoiseSpecError(f"--noise expects text such as 'wrong=0.1,miss=0.1', got {text!r}")
        out: dict = {}
        for part in (p.strip() for p in text.split(",")):
            if not part:
                continue
            key, eq, value = (s.strip() for s in part.partition("="))
            if not eq or key not in KEYS:
                raise NoiseSpecError(f"--noise: {part!r} is not KEY=VALUE with KEY one of {', '.join(KEYS)}")
            if key in out:
                raise NoiseSpecError(f"--noise: {key} is given twice")
            out[key] = _value(key, value)
        return cls(**out, given=tuple(k for k in KEYS if k in out))

    @property
    def points(self) -> bool:
        """Whether the agent points through the scripted server (a pointing key was given)."""
        return any(k in self.given for k in POINTING_KEYS)

    def pointing_text(self, episode_seed: int = 0) -> str | None:
        """The scripted pointing server's own spec (``bklva.envs.pointing_server.ScriptedPointing``) for
        the episode of ``episode_seed``, None where no pointing key was given."""
        if not self.points:
            return None
        return (f"jitter={self.jitter:g},miss={self.miss:g},false={self.false},bias={self.bias:g},"
                f"seed={self.seed * 100_003 + episode_seed}")

    def oracle(self, episode_seed: int, wrong: float | None = None) -> NoiseModel:
        """The oracle perceiver's noise for the episode of ``episode_seed`` (``wrong``: a sweep's rate
        instead of the spec's own)."""
        return NoiseModel(self.wrong if wrong is None else wrong, self.abstain, (self.seed * 100_003 + episode_seed) % 2**32,
                          self.sticky, self.bias, self.confident)

    def text(self) -> str:
        """The canonical text of the keys given (for records and page headings)."""
        return ",".join(f"{k}={_show(getattr(self, k))}" for k in self.given) or "none"

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "given"}


def check_alone(spec: NoiseSpec, noise_wrong, noise_abstain, scripted_pointing) -> None:
    """``--noise`` gives every noise at once: the older single options beside it are an error."""
    if noise_wrong or noise_abstain or scripted_pointing is not None:
        raise NoiseSpecError("--noise gives all the noise at once: drop --noise-wrong / --noise-abstain / "
                             "--scripted-pointing (their keys: wrong, abstain, jitter, miss, false)")


def _rate(name: str, p) -> float:
    if isinstance(p, bool) or not isinstance(p, (int, float)) or math.isnan(p) or not 0.0 <= p <= 1.0:
        raise NoiseSpecError(f"--noise: {name} must be a rate in [0, 1], got {p!r}")
    return float(p)


def _value(key: str, text: str):
    try:
        if key in _INT_KEYS:
            return int(text)
        v = float(text)
    except ValueError:
        kind = "a whole number" if key in _INT_KEYS else "a number"
        raise NoiseSpecError(f"--noise: {key}={text!r} is not {kind}") from None
    return v


def _show(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)
