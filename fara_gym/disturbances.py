"""Joint friction and external disturbance torques of the paper (section 4.1), in N·m.

The laws themselves are ``fara_gym.kernels.friction`` and ``disturbance_torque`` (the
env's step applies them); these are their array forms for callers and tests.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from fara_gym.kernels import disturbance_terms, disturbance_torque, friction

# f_r,i(q̇_i) = 0.01 sign(q̇_i) + 2 q̇_i for every joint.
COULOMB = 0.01  # N·m
VISCOUS = 2.0  # N·m·s/rad
# The printed τ_d's amplitudes a11, a12, a21, a22, a31, a32 [N·m].
PRINTED_AMPLITUDES = (4.5, 1.5, 6.5, -1.7, 5.5, 3.2)


def friction_torque(qd: NDArray, coulomb: float = COULOMB, viscous: float = VISCOUS) -> NDArray:
    """Coulomb + viscous friction (..., 3) [N·m] at joint velocities ``qd`` (..., 3) [rad/s]."""
    return friction(np.asarray(qd, dtype=np.float64), coulomb, viscous)


def disturbance_at(t: NDArray | float, amplitudes: Sequence[float]) -> NDArray:
    """τ_d(t) (..., 3) [N·m] at times ``t`` (...,) [s] for six signed amplitudes [N·m]."""
    t = np.asarray(t, dtype=np.float64)
    return np.stack(np.broadcast_arrays(*disturbance_torque(disturbance_terms(t), amplitudes, 1.0)),
                    axis=-1)


def paper_disturbance(t: NDArray | float) -> NDArray:
    """External torques τ_d(t) (..., 3) [N·m] at times ``t`` (...,) [s], as printed.

    The env applies its plant's reading (``fara_gym.plants.PlantReading.disturbance``);
    this is the printed one (``plant="as_printed"``), kept as the reference it is tested
    against bit for bit.

    τ_d1 = 4.5 sin t + 1.5 sin 2t; τ_d2 = 6.5 sin(t − π) − 1.7 cos(2t − π/2);
    τ_d3 = 5.5 sin(3t/2) + 3.2 cos(2t − π/2).
    """
    return disturbance_at(t, PRINTED_AMPLITUDES)
