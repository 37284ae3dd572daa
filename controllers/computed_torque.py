"""Computed torque (PD plus the nominal model): the simplest model-based baseline."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.base import ControllerPolicy, StepModel
from controllers.config import POSITIVE, check_fields
from controllers.laws import computed_torque_law, computed_torque_step, record_type


@dataclass(frozen=True)
class ComputedTorqueConfig:
    """u = ĥ + Ŵ (p̈_d − K_d ė1 − K_p e1). K_p [1/s²], K_d [1/s] > 0; the defaults
    place both closed-loop poles of each joint near −10 rad/s (critically damped)."""

    kp: float = 100.0
    kd: float = 20.0

    def __post_init__(self) -> None:
        check_fields(self, {"kp": POSITIVE, "kd": POSITIVE})


ComputedTorqueParams = record_type(ComputedTorqueConfig, "ComputedTorqueParams")


class ComputedTorque(ControllerPolicy):
    """CT. The law is ``controllers.laws.computed_torque_law``; with a numba-backed nominal
    model each call is one compiled step (``controllers.laws.computed_torque_step``)."""

    config_class, params_class = ComputedTorqueConfig, ComputedTorqueParams

    def _compute_torque(self, obs, reset):
        if not self._compiled:
            return super()._compute_torque(obs, reset)
        out = np.empty((1, obs.shape[0], 3))
        computed_torque_step(obs, *self._model_args, self._struct, out)
        self.internals = {"torque": out[0]}
        return out[0]

    def _control(self, m: StepModel, reset):
        tau = m.torque(computed_torque_law(m.e1, m.e2, m.qdd_ref, self.params))
        self.internals = {"torque": tau}
        return tau
