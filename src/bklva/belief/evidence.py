"""Evidence arithmetic: a log-odds value per atom, and when it counts as knowledge.

Each atom the perceiver can be asked about carries ``l = log P(true) / P(false)``.
An answer that, on its own, makes the atom true with probability ``p`` adds
``log(p / (1 - p))``: answers are independent given the world, so their log-odds add
(the naive-Bayes fusion of a binary sensor). An answer from a perceiver with error
rate ``q`` weighs ``+-log((1 - q) / q)``; with ``q = 0`` it is certainty (infinite
log-odds), which is exact perception. An action that changes the atom resets its
value as the transition model says (``EFFECT_LOG_ODDS`` for a modelled effect, 0 for
an effect that leaves the atom uncertain) and drops the evidence gathered before it.

The planner still sees three values: known true when ``P >= c``, known false when
``P <= 1 - c``, unknown otherwise (``c`` is the confidence threshold). So with
``q = 0.1`` and ``c = 0.95`` one answer (P = 0.9) leaves the atom unknown and the
K-translation, unchanged, plans another look; two agreeing answers (P = 0.988) make
it known.
"""

from __future__ import annotations

import math

from bklva.errors import BklvaError

DEFAULT_CONFIDENCE = 0.95
DEFAULT_ASSUMED_WRONG_MODEL = 0.1  # for model perceivers, whose error rate nobody measured

# A modelled action effect is trusted like P = 0.999: above any sensible threshold, yet one
# confident answer against it (from a perceiver that is not exact) brings it back to unknown,
# so the agent looks again rather than acting on either.
EFFECT_PROBABILITY = 0.999
INF = math.inf


def logit(p: float) -> float:
    """``log(p / (1 - p))``, infinite at 0 and 1."""
    if p <= 0.0:
        return -INF
    if p >= 1.0:
        return INF
    return math.log(p / (1.0 - p))


def probability(l: float) -> float:
    """The probability of a log-odds value (numerically safe at both ends)."""
    if l == INF:
        return 1.0
    if l == -INF:
        return 0.0
    if l >= 0:
        return 1.0 / (1.0 + math.exp(-l))
    e = math.exp(l)
    return e / (1.0 + e)


EFFECT_LOG_ODDS = logit(EFFECT_PROBABILITY)


def fuse(l: float, w: float) -> float:
    """Add one answer's log-odds ``w`` to ``l``.

    Certain answers (infinite ``w``) replace what was held: the newest certain answer wins,
    which is exact perception's rule (a world that changed unmodelled is believed as seen).
    A finite answer does not move a value held with certainty.
    """
    if math.isinf(w):
        return w
    if math.isinf(l):
        return l
    return l + w


def check_probability(p: float, what: str = "probability") -> float:
    """``p`` as a float in [0, 1], or a BklvaError that says what was wrong."""
    try:
        p = float(p)
    except (TypeError, ValueError):
        raise BklvaError(f"{what} must be a number in [0, 1], got {p!r}") from None
    if math.isnan(p) or not 0.0 <= p <= 1.0:
        raise BklvaError(f"{what} must be a number in [0, 1], got {p}")
    return p


def _number(x, flag: str, ok, span: str) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        raise BklvaError(f"{flag} must be a number in {span}, got {x!r}") from None
    if math.isnan(x) or not ok(x):
        raise BklvaError(f"{flag} must be a number in {span}, got {x}")
    return x


def check_confidence(c: float) -> float:
    """The confidence threshold: strictly between 0.5 and 1."""
    return _number(c, "--confidence", lambda x: 0.5 < x < 1.0, "(0.5, 1)")


def check_assumed_wrong(q: float) -> float:
    """An assumed error rate: in [0, 0.5) (0.5 would make every answer worthless)."""
    return _number(q, "--assume-wrong", lambda x: 0.0 <= x < 0.5, "[0, 0.5)")


def answer_probability(value: bool, wrong: float) -> float:
    """P(atom true) from one answer ``value`` of a perceiver wrong with probability ``wrong``."""
    return 1.0 - wrong if value else wrong


def threshold(confidence: float) -> float:
    """The log-odds an atom needs to count as known true (its negation: known false)."""
    return logit(confidence)
