"""The schemas' shared checks: ranges, choices, and the whole-config number check."""
from __future__ import annotations

import math
from contextlib import contextmanager


def at_least(name: str, value, low) -> None:
    if value < low:
        raise ValueError(f"{name} must be >= {low}, got {value}")


def positive(name: str, value) -> None:
    if not value > 0:
        raise ValueError(f"{name} must be > 0, got {value}")


def one_of(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")


def in_unit_interval(name: str, value, open_: bool = False) -> None:
    """``value`` in ``[0, 1]``, or ``(0, 1)`` when ``open_``."""
    if not (0.0 < value < 1.0 if open_ else 0.0 <= value <= 1.0):
        raise ValueError(f"{name} must be in {'(0, 1)' if open_ else '[0, 1]'}, got {value}")


@contextmanager
def section(prefix: str):
    """An owner's ``ValueError`` ("distance must be ...") as the config key's ("reward.subgoal.distance must be ...")."""
    try:
        yield
    except ValueError as error:
        raise type(error)(f"{prefix}{error}") from None


def check_numbers(value, key: str = "") -> None:
    """Every integer a count, size, index, step, seed or port (``[0, 2**63)``, what torch takes); every float finite.

    Checked for every key, before the schemas' own ranges, so no value reaches numpy, torch or an
    estimate as NaN, infinity, a negative seed or an integer that overflows.
    """
    if isinstance(value, dict):
        for name, item in value.items():
            check_numbers(item, f"{key}.{name}" if key else str(name))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            check_numbers(item, f"{key}[{index}]")
    elif isinstance(value, int) and not isinstance(value, bool) and not 0 <= value < 2**63:
        raise ValueError(f"{key} must be an integer in [0, 2**63), got {value}")
    elif isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{key} must be a finite number, got {value}")
