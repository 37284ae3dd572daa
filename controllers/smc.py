"""Conventional SMC with the three observers watching it: the setup of Example 1 (Fig. 3).

The observers estimate D alongside; the control law does not use their estimates, so all
three see the same closed-loop trajectory and can be compared on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.base import ControllerPolicy, StepModel
from controllers.config import POSITIVE, check_fields
from controllers.laws import as_struct, record_type, smc_law, smc_step
from controllers.observers import FxTDO, FxTDOParams, TOSMO, TOSMOParams, make_observer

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


SMCParams = record_type(SMCConfig, "SMCParams", derived=("saturation",))  # what ``smc_law`` reads
_OBSERVER_STATE = ("v1", "v2", "d_hat", "q_prev", "qd_prev", "w_prev", "h_prev")


class ConventionalSMC(ControllerPolicy):
    """Conventional SMC; ``observers`` names the observers run beside it (Example 1).

    The laws are ``controllers.laws.smc_law`` and the observers' ``tosmo_advance`` /
    ``fxtdo_advance``; with a numba-backed nominal model each call is one compiled step
    (``controllers.laws.smc_step``) for the controller and all its observers, whose public
    state arrays are then views of one stacked array per field (updated in place)."""

    config_class, params_class = SMCConfig, SMCParams

    def __init__(self, nominal_model, dt, torque_limit, config: SMCConfig | None = None,
                 observers: tuple[str, ...] = ("observer1", "observer2", "observer3")):
        super().__init__(nominal_model, dt, torque_limit, config)
        self.observers = {name: make_observer(name, self.dt) for name in observers}
        # The compiled step's gains: a TOSMO record and an FxTDO record per observer (the
        # one its kind does not read is zeros).
        obs = list(self.observers.values())
        self._kinds = np.array([0 if isinstance(o, TOSMO) else 1 for o in obs], dtype=np.int64)
        zero_t, zero_f = TOSMOParams(0.0, 0.0, 0.0, 0.0), FxTDOParams(0.0, 0.0, 0.0)
        self._tosmo = np.concatenate([as_struct(o.params if isinstance(o, TOSMO) else zero_t) for o in obs]
                                     or [as_struct(zero_t)[:0]]).view(np.recarray)
        self._fxtdo = np.concatenate([as_struct(o.params if isinstance(o, FxTDO) else zero_f) for o in obs]
                                     or [as_struct(zero_f)[:0]]).view(np.recarray)

    def _derived_params(self):
        return {"saturation": self.config.reaching == "saturation"}

    def _allocate(self, n):
        for obs in self.observers.values():
            obs.allocate(n)
        if self._compiled:
            obs = list(self.observers.values())
            self._stacked = tuple(np.stack([getattr(o, f) for o in obs]) if obs
                                  else np.zeros((0, n, 3, 3) if f == "w_prev" else (0, n, 3))
                                  for f in _OBSERVER_STATE)
            for j, o in enumerate(obs):
                for f, arr in zip(_OBSERVER_STATE, self._stacked):
                    setattr(o, f, arr[j])

    def _compute_torque(self, obs, reset):
        if not self._compiled:
            return super()._compute_torque(obs, reset)
        out = np.empty((2 + len(self.observers), obs.shape[0], 3))
        smc_step(obs, reset, *self._model_args, self._struct, self._kinds, self._tosmo, self._fxtdo,
                 self.dt, *self._stacked, out)
        self.internals = {f"d_hat_{name}": out[2 + j] for j, name in enumerate(self.observers)}
        self.internals.update(s=out[0], torque=out[1])
        return out[1]

    def _control(self, m: StepModel, reset):
        # Every observer sees the same loop: one solve for Ŵ⁻¹(u − ĥ) of the previous step.
        first = next(iter(self.observers.values()), None)
        nominal = first.nominal_acceleration(m) if first is not None else None
        for name, obs in self.observers.items():
            self.internals[f"d_hat_{name}"] = obs.step(m, reset, nominal).copy()
        s, a = smc_law(m.e1, m.e2, m.qdd_ref, self.params)
        tau = m.torque(a)
        self.internals.update(s=s, torque=tau)
        return tau
