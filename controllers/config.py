"""Validation shared by the controllers' typed configurations."""

from __future__ import annotations

import math


def check_range(name: str, value: float, low: float = -math.inf, high: float = math.inf,
                low_open: bool = False, high_open: bool = False) -> float:
    """Return ``value`` as float if it lies in the range, else raise ``ValueError`` naming it."""
    if isinstance(value, (str, bytes, bool)):  # float("2") and float(True) would pass
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    ok = math.isfinite(x) and (x > low if low_open else x >= low) and (x < high if high_open else x <= high)
    if not ok:
        lo, hi = ("(" if low_open else "["), (")" if high_open else "]")
        raise ValueError(f"{name} must be in {lo}{low}, {high}{hi}, got {value!r}")
    return x


def check_fields(config: object, ranges: dict[str, tuple]) -> None:
    """Check every named field of a (frozen) dataclass against ``(low, high, low_open, high_open)``."""
    for name, (low, high, low_open, high_open) in ranges.items():
        object.__setattr__(config, name, check_range(name, getattr(config, name), low, high,
                                                     low_open, high_open))


POSITIVE = (0.0, math.inf, True, False)
NON_NEGATIVE = (0.0, math.inf, False, False)
