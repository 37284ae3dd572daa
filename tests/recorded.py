"""Comparing a fresh result with a number recorded in a file.

A number in a file (``tests/data``, ``docs``) was computed on one machine. numpy's BLAS and
LAPACK kernels and glibc's libm variants are chosen per CPU, so the same code on another
CPU agrees with the file to a tolerance, not bit for bit. Every comparison of a fresh
float with a recorded one goes through ``assert_recorded``, with its tolerance and the
reason for it. Exact equality stays where one machine guarantees it by itself: two runs
in one process, a copy, a resume, the vector env against the single env, the compiled
path against the numpy path. ``tests/README.md`` states the rule and
``tests/test_recorded_rule.py`` scans the suite for it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

EPS = float(np.finfo(np.float64).eps)


def assert_recorded(actual: ArrayLike, recorded: ArrayLike, *, rtol: float = 0.0,
                    atol: float = 0.0, why: str, err_msg: str = "") -> None:
    """``actual`` agrees with ``recorded`` within ``atol + rtol·|recorded|``, elementwise
    (NaN where the recording has NaN); ``why`` says what the tolerance rests on."""
    if not why.strip():
        raise ValueError("assert_recorded needs the reason for its tolerance (why=...)")
    if rtol == 0.0 and atol == 0.0:
        raise ValueError("a recorded float is compared within a tolerance; exact equality "
                         "is for results of the same machine (see tests/README.md)")
    np.testing.assert_allclose(actual, recorded, rtol=rtol, atol=atol, equal_nan=True,
                               err_msg=f"{err_msg} [tolerance: {why}]")


def normwise(recorded: ArrayLike, rel: float) -> float:
    """An absolute tolerance of ``rel`` times the largest finite magnitude in ``recorded``:
    for a trajectory, whose last-bit differences scale with its size, not with each
    sample's (a tracking error crosses zero). An array of zeros (a term switched off) is
    exact on every CPU: its tolerance is the smallest normal number."""
    values = np.abs(np.asarray(recorded, dtype=float))
    values = values[np.isfinite(values)]
    return rel * max(float(values.max()) if values.size else 0.0, float(np.finfo(float).tiny))
