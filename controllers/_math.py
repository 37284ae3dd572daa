"""Element-wise helpers of sliding-mode control, on arrays of any shape."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def spow(x: NDArray, a: float) -> NDArray:
    """[x]^a = |x|^a · sign(x), with sign(0) = 0 (so [0]^0 = 0)."""
    return np.abs(x) ** a * np.sign(x)


def floored_abs(x: NDArray, floor: float) -> NDArray:
    """max(|x|, floor): keeps negative powers of |x| finite (the guard of A1 and A4)."""
    return np.maximum(np.abs(x), floor)
