"""Computed torque (PD plus the nominal model): the simplest model-based baseline."""

from __future__ import annotations

from dataclasses import dataclass

from controllers.base import ControllerPolicy, StepModel
from controllers.config import POSITIVE, check_fields


@dataclass(frozen=True)
class ComputedTorqueConfig:
    """u = ĥ + Ŵ (p̈_d − K_d ė1 − K_p e1). K_p [1/s²], K_d [1/s] > 0; the defaults
    place both closed-loop poles of each joint near −10 rad/s (critically damped)."""

    kp: float = 100.0
    kd: float = 20.0

    def __post_init__(self) -> None:
        check_fields(self, {"kp": POSITIVE, "kd": POSITIVE})


class ComputedTorque(ControllerPolicy):
    config_class = ComputedTorqueConfig

    def _control(self, m: StepModel, reset):
        c = self.config
        tau = m.torque(m.qdd_ref - c.kd * m.e2 - c.kp * m.e1)
        self.internals = {"torque": tau}
        return tau
