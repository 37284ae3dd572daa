"""Joint friction and external disturbance torques of the paper (section 4.1), in N·m."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

# f_r,i(q̇_i) = 0.01 sign(q̇_i) + 2 q̇_i for every joint.
COULOMB = 0.01  # N·m
VISCOUS = 2.0  # N·m·s/rad


def friction_torque(qd: NDArray, coulomb: float = COULOMB, viscous: float = VISCOUS) -> NDArray:
    """Coulomb + viscous friction (..., 3) [N·m] at joint velocities ``qd`` (..., 3) [rad/s]."""
    return coulomb * np.sign(qd) + viscous * qd


def paper_disturbance(t: NDArray | float) -> NDArray:
    """External torques τ_d(t) (..., 3) [N·m] at times ``t`` (...,) [s], as printed.

    The env applies its plant's reading (``fara_gym.plants.PlantReading.disturbance``);
    this is the printed one (``plant="as_printed"``), kept as the reference it is tested
    against bit for bit.

    τ_d1 = 4.5 sin t + 1.5 sin 2t; τ_d2 = 6.5 sin(t − π) − 1.7 cos(2t − π/2);
    τ_d3 = 5.5 sin(3t/2) + 3.2 cos(2t − π/2).
    """
    if isinstance(t, float):  # the env's per-step call: scalar math is 5x faster than ufuncs
        return np.array((4.5 * math.sin(t) + 1.5 * math.sin(2.0 * t),
                         6.5 * math.sin(t - math.pi) - 1.7 * math.cos(2.0 * t - math.pi / 2.0),
                         5.5 * math.sin(1.5 * t) + 3.2 * math.cos(2.0 * t - math.pi / 2.0)))
    t = np.asarray(t, dtype=np.float64)
    return np.stack(
        (
            4.5 * np.sin(t) + 1.5 * np.sin(2.0 * t),
            6.5 * np.sin(t - np.pi) - 1.7 * np.cos(2.0 * t - np.pi / 2.0),
            5.5 * np.sin(1.5 * t) + 3.2 * np.cos(2.0 * t - np.pi / 2.0),
        ),
        axis=-1,
    )
