"""Conventional SMC with the three observers watching it: the setup of Example 1 (Fig. 3).

The observers estimate D alongside; the control law does not use their estimates, so all
three see the same closed-loop trajectory and can be compared on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.base import ControllerPolicy, StepModel
from controllers.config import POSITIVE, check_fields
from controllers.observers import make_observer

REACHING_LAWS = ("saturation", "sign")


@dataclass(frozen=True)
class SMCConfig:
    """s = ė1 + c e1, u = Ŵ (−c ė1 + p̈_d − k sat(s/φ)) + ĥ (the spec's reading, with a
    boundary layer; the paper does not print its SMC). c [1/s] > 0; k [rad/s²] > 0 must
    exceed |D| on the paper's setup, measured below ~25 rad/s² on this plant, hence 30.

    ``boundary_layer`` φ [rad/s] > 0: with a bare sign(s) the torque switches by ±2kŴ
    every few steps, and since D contains the model error 0.15·Ŵ⁻¹-scaled torque
    (D = W⁻¹((1 − 1/0.85) u − f_r − τ_d) on this setup), D itself would chatter by
    ±5 rad/s²: no observer can follow a square wave at 500 Hz, and the comparison would
    measure that chatter instead of the observers. sat(s/φ) keeps u, hence D, smooth.

    ``reaching``: Example 1's base law is not printed, so it is a choice:
    ``"saturation"`` (k sat(s/φ), default) or ``"sign"`` (k sign(s), the spec's literal
    law, ``boundary_layer`` unused). How much the observer numbers move with it, and the
    rule that picks the default, are in docs/plant_identification.md.
    """

    c: float = 5.0
    k: float = 30.0
    boundary_layer: float = 0.05
    reaching: str = "saturation"

    def __post_init__(self) -> None:
        check_fields(self, {"c": POSITIVE, "k": POSITIVE, "boundary_layer": POSITIVE})
        if self.reaching not in REACHING_LAWS:
            raise ValueError(f"reaching must be one of {REACHING_LAWS}, got {self.reaching!r}")


class ConventionalSMC(ControllerPolicy):
    """Conventional SMC; ``observers`` names the observers run beside it (Example 1)."""

    config_class = SMCConfig

    def __init__(self, nominal_model, dt, torque_limit, config: SMCConfig | None = None,
                 observers: tuple[str, ...] = ("observer1", "observer2", "observer3")):
        super().__init__(nominal_model, dt, torque_limit, config)
        self.observers = {name: make_observer(name, self.dt) for name in observers}

    def _allocate(self, n):
        for obs in self.observers.values():
            obs.allocate(n)

    def _control(self, m: StepModel, reset):
        c = self.config
        # Every observer sees the same loop: one solve for Ŵ⁻¹(u − ĥ) of the previous step.
        first = next(iter(self.observers.values()), None)
        nominal = first.nominal_acceleration(m) if first is not None else None
        for name, obs in self.observers.items():
            self.internals[f"d_hat_{name}"] = obs.step(m, reset, nominal).copy()
        s = m.e2 + c.c * m.e1
        switch = (np.clip(s / c.boundary_layer, -1.0, 1.0) if c.reaching == "saturation"
                  else np.sign(s))
        tau = m.torque(m.qdd_ref - c.c * m.e2 - c.k * switch)
        self.internals.update(s=s, torque=tau)
        return tau
