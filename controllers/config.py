"""Validation shared by the controllers' typed configurations (on ``fara_gym.validation``)."""

from __future__ import annotations

import math

from fara_gym.validation import check_number


def check_range(name: str, value: float, low: float = -math.inf, high: float = math.inf,
                low_open: bool = False, high_open: bool = False) -> float:
    """``value`` as float if it is a finite number in the range, else a ``ValueError``
    naming it (``fara_gym.validation.check_number``: one rule for what a number is)."""
    return check_number(name, value, None if low == -math.inf else low, None if high == math.inf else high,
                        low_open, high_open)


def check_fields(config: object, ranges: dict[str, tuple]) -> None:
    """Check every named field of a (frozen) dataclass against ``(low, high, low_open, high_open)``."""
    for name, (low, high, low_open, high_open) in ranges.items():
        object.__setattr__(config, name, check_range(name, getattr(config, name), low, high,
                                                     low_open, high_open))


POSITIVE = (0.0, math.inf, True, False)
NON_NEGATIVE = (0.0, math.inf, False, False)
