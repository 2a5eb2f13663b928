"""The stated range of every number a user gives bklva, declared once.

Every numeric option of the command line and every numeric field of the Python API's
configuration dataclasses (``FastDownwardConfig``, ``AgentConfig``, ``EvalConfig``,
``ModelOptions``) is checked against :data:`RANGES` - the command line before any
command starts (``bklva.cli.check_options``, which refuses an int or float option that
has no entry here, so a new option cannot go unchecked), a dataclass when it is made
(:func:`check_fields`). ``nan``, ``inf``, negatives and numbers too large for what they
feed (a planner's ``setrlimit``, a ``select`` timeout, integer plan costs) are refused
with one line that says the range, never a traceback or a silently wrong run.

The upper bounds are limits of what the number is used for, not of taste: seconds are
handed to timers that overflow near 1e9, memory to ``setrlimit`` in bytes, costs are
scaled to integers for the planner, counts size lists held in memory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bklva.errors import BklvaError


class OptionError(BklvaError, ValueError):
    """A number outside its stated range (a ValueError too, for callers of the Python API)."""


@dataclass(frozen=True)
class Range:
    """A closed or half-open interval of whole or real numbers: ``[least, most]`` unless ``open_low``/``open_high``."""

    kind: str  # "int" or "real"
    least: float
    most: float
    unit: str = ""
    open_low: bool = False
    open_high: bool = False
    noun: str = ""  # what the message calls it ("a probability"); by default "a (whole) number"

    def text(self) -> str:
        """The range in words: ``a whole number in [1, 1,000]``."""
        lo, hi = _number(self.least), _number(self.most)
        what = self.noun or ("a whole number" if self.kind == "int" else "a number")
        unit = f" of {self.unit}" if self.unit else ""
        return f"{what}{unit} in {'(' if self.open_low else '['}{lo}, {hi}{')' if self.open_high else ']'}"

    def why(self, value) -> str:
        """What ``value`` (outside the range) should have been, said the way that fits how it is wrong."""
        if self.noun or isinstance(value, bool) or not isinstance(value, (int, float)) or (
                self.kind == "int" and not isinstance(value, int)):
            return self.text()
        unit = f" {self.unit}" if self.unit else ""
        lo, hi = _number(self.least), _number(self.most)
        if self.kind == "real" and not math.isfinite(value):
            low = f"above {lo}" if self.open_low else f"of at least {lo}"
            return f"a finite number{' of' + unit if unit else ''} {low} (and at most {hi})"
        if value <= self.least:
            if self.open_low:
                return f"a finite number{' of' + unit if unit else ''} above {lo} (and at most {hi})"
            return f"at least {lo}{unit} (and at most {hi})"
        return f"{'below' if self.open_high else 'at most'} {hi}{unit}"

    def holds(self, value) -> bool:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        if self.kind == "int" and not isinstance(value, int):
            return False
        if isinstance(value, float) and not math.isfinite(value):
            return False
        low_ok = value > self.least if self.open_low else value >= self.least
        high_ok = value < self.most if self.open_high else value <= self.most
        return low_ok and high_ok


def _number(x: float) -> str:
    return f"{int(x):,}" if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


SECONDS_MAX = 1_000_000  # about 11.6 days; far beyond any run, far below what timers can hold
_SECONDS = Range("real", 0, SECONDS_MAX, "seconds", open_low=True)
_PROBABILITY = Range("real", 0.0, 1.0, noun="a probability")
_COST = Range("real", 0, 1_000_000)  # costs are scaled and rounded to the planner's integers

# Option destination (the CLI's ``--planner-timeout`` is ``planner_timeout``) -> its range.
RANGES: dict[str, Range] = {
    "seed": Range("int", 0, 2**32 - 1),  # numpy's legacy seeding takes at most 32 bits
    "runs": Range("int", 1, 1_000_000),
    "max_steps": Range("int", 1, 1_000_000_000),  # a limit, not a size: the UP tree sets it to 10**9
    "max_planner_calls": Range("int", 1, 1_000_000_000),
    "doubt_levels": Range("int", 0, 1000),
    "max_worlds": Range("int", 1, 100_000_000),
    "tagged_max_worlds": Range("int", 1, 100_000),
    "implied_literals": Range("int", 0, 4),
    "planner_memory": Range("int", 1, 16 * 2**20, "MB"),  # 16 TiB: setrlimit takes bytes in 64 bits
    "samples": Range("int", 1, 1000),
    "seeds": Range("int", 1, 1_000_000),
    "workers": Range("int", 1, 1024),
    "attempts": Range("int", 1, 1000),
    "max_states": Range("int", 1, 1_000_000),
    "extra_views": Range("int", 0, 64),  # RISE export: other viewpoints per state (bklva.envs.rise.export)
    "planner_timeout": _SECONDS,
    "model_timeout": _SECONDS,
    "episode_timeout": _SECONDS,
    "noise_wrong": _PROBABILITY,
    "noise_abstain": _PROBABILITY,
    "sensing_cost": _COST,
    "assumption_weight": _COST,
    "confidence": Range("real", 0.5, 1.0, open_low=True, open_high=True, noun="a number"),
    "assume_wrong": Range("real", 0.0, 0.5, open_high=True, noun="a number"),
    "assume_sticky": Range("real", 0.0, 1.0, noun="a number"),
    # The existence model's rates (``--existence prior=P,miss=P,false=P``, bklva.belief.objects.ExistenceModel)
    "existence_prior": Range("real", 0.0, 1.0, open_low=True, noun="a probability"),
    "existence_miss": Range("real", 0.0, 1.0, open_high=True, noun="a probability"),
    "existence_false": Range("real", 0.0, 1.0, open_high=True, noun="a probability"),
    "model_rate": Range("real", 0, 1_000_000, "requests per minute", open_low=True),
}


def option_name(key: str) -> str:
    """``planner_timeout`` -> ``--planner-timeout``."""
    return "--" + key.replace("_", "-")


def check_value(key: str, value, name: str | None = None) -> None:
    """Raise an OptionError unless ``value`` lies in ``RANGES[key]``; ``name`` is what the message calls it."""
    r = RANGES[key]
    if not r.holds(value):
        shown = f"{value:,}" if isinstance(value, int) and not isinstance(value, bool) else repr(value) \
            if not isinstance(value, float) else f"{value:g}"
        raise OptionError(f"{name or option_name(key)} must be {r.why(value)}, got {shown}")


def check_fields(obj, fields: dict[str, str]) -> None:
    """Check a config dataclass's fields (field name -> key of RANGES); None means "not given"."""
    for field_name, key in fields.items():
        value = getattr(obj, field_name)
        if value is None:
            continue
        values = value if isinstance(value, (tuple, list)) else (value,)
        for v in values:
            check_value(key, v, f"{type(obj).__name__}.{field_name} ({option_name(key)})")
