"""The paper's metrics, as pure functions of recorded trajectories.

Conventions: ``t`` (N,) [s] are sample times, ``e`` (N, 3) tracking errors q − q_d [rad]
sampled at ``t`` (including the initial state at t = 0), ``u`` (M, 3) the applied
torques [N·m], one per control step.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

TRANSIENT_END_S = 1.5  # the paper's split between transient and steady state


def rmse(e: NDArray, mask: NDArray) -> NDArray:
    """Per-joint RMSE (3,) over the samples in ``mask``; NaN where ``mask`` is empty."""
    if not np.any(mask):
        return np.full(e.shape[-1], np.nan)
    return np.sqrt(np.mean(e[mask] ** 2, axis=0))


def chattering(u: NDArray) -> NDArray:
    """Σ_i |u_{i+1} − u_i| per joint (3,) [N·m] (Table 3)."""
    return np.sum(np.abs(np.diff(u, axis=0)), axis=0)


def overshoot(e: NDArray) -> NDArray:
    """Peak overshoot per joint (3,) [rad]: the largest excursion past the reference on
    the side opposite the initial error, 0 if the error never changes sign."""
    side = -np.sign(e[0])
    side = np.where(side == 0, 1.0, side)
    return np.maximum(0.0, np.max(side * e, axis=0))


def tracking_metrics(t: NDArray, e: NDArray, u: NDArray,
                     split: float = TRANSIENT_END_S) -> dict[str, list[float]]:
    """Table 2 and 3 metrics plus overshoot and the largest steady-state error."""
    transient, steady = t < split, t >= split
    max_steady = (np.max(np.abs(e[steady]), axis=0) if np.any(steady)
                  else np.full(3, np.nan))
    return {
        "rmse_transient": rmse(e, transient).tolist(),
        "rmse_steady": rmse(e, steady).tolist(),
        "chattering": chattering(u).tolist(),
        "max_abs_error_steady": max_steady.tolist(),
        "overshoot": overshoot(e).tolist(),
    }


def settling_time(t: NDArray, err: NDArray, band: NDArray | float) -> NDArray:
    """First time (3,) [s] after which |err| stays within ``band`` until the end; the last
    sample time where it never does (the caller reports it as not settled)."""
    outside = np.abs(err) > band  # (N, 3)
    last_out = np.where(outside.any(axis=0), len(t) - 1 - np.argmax(outside[::-1], axis=0), -1)
    idx = np.minimum(last_out + 1, len(t) - 1)
    return np.where(last_out < 0, t[0], t[idx])


def observer_metrics(t: NDArray, d_hat: NDArray, d: NDArray, band: float,
                     first: float = 1.0) -> dict[str, list]:
    """Estimation-error RMS over [0, first) and [first, end], and the settling time into
    ``band`` [rad/s²]; ``settled`` says, per joint, whether the error ever settled."""
    err = d_hat - d
    ts = settling_time(t, err, band)
    settled = np.abs(err[-1]) <= band
    return {
        "rms_first_s": rmse(err, t < first).tolist(),
        "rms_rest": rmse(err, t >= first).tolist(),
        "settling_time_s": ts.tolist(),
        "settled": settled.tolist(),
    }
