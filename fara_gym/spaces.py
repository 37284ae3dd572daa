"""The observation layout and the conversion between torques and actions.

Observation (float64, shape (19,)): every field is a named slice of ``OBS``, so no caller
indexes by hand: ``obs[..., OBS.q]``.

| slice       | field                                   | unit   |
|-------------|-----------------------------------------|--------|
| ``q``       | joint positions p                        | rad    |
| ``qd``      | joint velocities ṗ                       | rad/s  |
| ``q_ref``   | reference p_d at this step               | rad    |
| ``qd_ref``  | reference velocity ṗ_d                   | rad/s  |
| ``qdd_ref`` | reference acceleration p̈_d               | rad/s² |
| ``torque``  | torque applied in the previous step       | N·m    |
| ``time``    | simulated time of this observation (1,)  | s      |

Action: joint torques normalised by the environment's torque limits, ``a = τ / τ_max``
in [-1, 1]³ (see ``FaraAT2Env``). Controllers compute N·m and convert with
``torque_to_action``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray


class ObsLayout(NamedTuple):
    q: slice = slice(0, 3)
    qd: slice = slice(3, 6)
    q_ref: slice = slice(6, 9)
    qd_ref: slice = slice(9, 12)
    qdd_ref: slice = slice(12, 15)
    torque: slice = slice(15, 18)
    time: slice = slice(18, 19)


OBS = ObsLayout()
OBS_DIM = 19


def torque_to_action(tau: NDArray, torque_limit: NDArray) -> NDArray:
    """Torques (..., 3) [N·m] to normalised actions (..., 3); not clipped (the env clips)."""
    return np.asarray(tau, dtype=np.float64) / torque_limit


def action_to_torque(action: NDArray, torque_limit: NDArray) -> NDArray:
    """Normalised actions (..., 3) to torques (..., 3) [N·m]."""
    return np.asarray(action, dtype=np.float64) * torque_limit
