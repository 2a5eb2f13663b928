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
from bklva.limits import check_value

DEFAULT_CONFIDENCE = 0.95
DEFAULT_ASSUMED_WRONG_MODEL = 0.1  # for model perceivers, whose error rate nobody measured
# For model perceivers, the stickiness the belief assumes unless told (``RobotAgentConfig.assume_sticky``).
# A model asked again about the same image at temperature 0 (or from a cache) gives the same
# answer, which argues for 1. But at 1 one view gives a model's answer at most P = 1 - 0.1 = 0.9,
# below the default confidence 0.95, so every atom would need a second, distinct view, and the
# environments cannot all give one yet: the simulator's look at an object renders the same image
# again, and on Spot the agent's looks around turn to the same poses (the Spot end-to-end tests
# end "stuck" at 1). Until the look from elsewhere covers every environment the default stays 0,
# the independence every page's model results were measured under; set 1 for a greedy model
# where views do change (docs/evidence.md).
DEFAULT_ASSUMED_STICKY_MODEL = 0.0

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


def _number(x, key: str) -> float:
    """``x`` as a float, checked against ``bklva.limits.RANGES[key]`` (the one table of ranges)."""
    check_value(key, x)
    return float(x)


def check_confidence(c: float) -> float:
    """The confidence threshold: strictly between 0.5 and 1."""
    return _number(c, "confidence")


def check_assumed_wrong(q: float) -> float:
    """An assumed error rate: in [0, 0.5) (0.5 would make every answer worthless)."""
    return _number(q, "assume_wrong")


def answer_probability(value: bool, wrong: float) -> float:
    """P(atom true) from one answer ``value`` of a perceiver wrong with probability ``wrong``."""
    return 1.0 - wrong if value else wrong


def threshold(confidence: float) -> float:
    """The log-odds an atom needs to count as known true (its negation: known false)."""
    return logit(confidence)


# -- fusion per view ------------------------------------------------------------------------
#
# Answers read off one image are not independent: a model at temperature 0 gives the same
# wrong answer to the same image every time it is asked. The belief therefore fuses answers
# per distinct view (``Answer.view``: the camera, its pose and the image's pixels) under a
# stated error model: a fraction ``s`` (the assumed stickiness) of the wrong answers are
# wrong for good on that image (probability ``rho = q * s`` per atom and view), the others
# flip independently at ``q' = q (1 - s) / (1 - rho)``, so each single answer is still wrong
# with probability ``q``. Views are independent of each other given the world; answers within
# one view are combined exactly under that mixture (``view_log_odds``). At ``s = 0`` this is
# the old independent sum; at ``s = 1`` a second answer from the same image adds nothing.


def sticky_rates(q: float, s: float) -> tuple[float, float]:
    """``(rho, q')``: the probability an (atom, view) is wrong for good, and the independent flip beside it."""
    rho = q * s
    return rho, (0.0 if rho >= 1.0 else (q - rho) / (1.0 - rho))


def _log(x: float) -> float:
    return math.log(x) if x > 0 else -INF


def _times(n: int, x: float) -> float:
    """``n * log(x)``, 0 where ``n`` is 0 (even at ``x = 0``)."""
    return 0.0 if n == 0 else n * _log(x)


def view_log_odds(n_true: int, n_false: int, q: float, s: float) -> float:
    """``log P(answers | true) / P(answers | false)`` for ``n_true`` answers "true" and ``n_false``
    answers "false" read off one view, under error rate ``q`` and stickiness ``s`` (see above).

    Answers the model calls impossible either way (both values from one view at ``s = 1``)
    are no evidence (0)."""
    if n_true == n_false == 0:
        return 0.0
    rho, qi = sticky_rates(q, s)

    def likelihood(agree: int, disagree: int) -> float:
        # independent flips on a view that is not stuck, or a view stuck wrong (every answer disagrees)
        free = _log(1.0 - rho) + _times(agree, 1.0 - qi) + _times(disagree, qi) if rho < 1.0 else -INF
        stuck = _log(rho) if agree == 0 else -INF
        if free == -INF:
            return stuck
        if stuck == -INF:
            return free
        m = max(free, stuck)
        return m + math.log(math.exp(free - m) + math.exp(stuck - m))

    lt, lf = likelihood(n_true, n_false), likelihood(n_false, n_true)
    if lt == lf == -INF:
        return 0.0
    return lt - lf


def check_assumed_sticky(s: float) -> float:
    """An assumed stickiness (the fraction of wrong answers that repeat on the same image): in [0, 1]."""
    return _number(s, "assume_sticky")


ViewRecord = tuple  # (answers "true", answers "false", log-odds of the answers with a probability of their own, how many)


def fuse_view(record: ViewRecord | None, value: bool, w: float, own: bool, q: float, s: float) -> tuple[ViewRecord, float]:
    """One more answer (``value``, weighing ``w`` alone; ``own``: its weight is the perceiver's
    probability) from a view that has given ``record`` so far: the new record and how far the
    answer moves its atom now. Answers weighed by the assumed rate combine by ``view_log_odds``;
    an answer with a probability of its own counts fully the first time its view gives one and
    ``1 - s`` times its weight after that."""
    nt, nf, pw, npw = record or (0, 0, 0.0, 0)
    before = view_log_odds(nt, nf, q, s) + pw
    if own:
        pw, npw = pw + (w if npw == 0 else (1.0 - s) * w), npw + 1
    elif value:
        nt += 1
    else:
        nf += 1
    new = (nt, nf, pw, npw)
    return new, view_log_odds(nt, nf, q, s) + pw - before
