"""A3: adaptive time-delay control (ATDC, eq. 33–35)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from controllers.base import ControllerPolicy, StepModel
from controllers.config import NON_NEGATIVE, POSITIVE, check_fields
from controllers.laws import atdc_adapt, atdc_law, atdc_step, atdc_surface, record_type

DECAY_READINGS = ("proportional", "exponential")


@dataclass(frozen=True)
class ATDCConfig:
    """ATDC with its own sign convention e = p_d − p.

        s = ė + K_d e + K_p ∫ e dt
        N̂_t = τ_{t−ι} − W̄ p̈_{t−ι}      (p̈ from the backward difference of q̇, ι = 1 step)
        τ_t = N̂_t + W̄ (p̈_d + K_d ė + K_p e) + W̄ (Λ3 s + K̂ sign(s))

    Table 1 (A3): W̄_ii = 4, K_p = K_d = 4, α = 0.3, ρ = 0.1, ι = 0.001 s, Λ3 = 4.

    ``w_bar`` [kg·m²]: the default is 1, not the paper's 4. Time-delay estimation needs
    ‖I − W⁻¹ W̄‖ < 1, i.e. 0 < W̄ < 2 λ_min(W); this arm's smallest inertia eigenvalue
    is about 0.79 kg·m² (at the paper's pose; ``ATDC`` docs and tests measure it over
    the episode), so W̄ must stay below ~1.6 and W̄ = 4 diverges within a second.
    1 keeps a margin on the smallest eigenvalue while staying as close to the paper's
    value as that allows. ``ATDCConfig.paper()`` keeps W̄ = 4 for the reproduction.

    Adaptive gain (eq. 35): K̂_i grows as |s_i|/α while ‖s‖ ≥ ρ. The decay branch is
    garbled in the paper ("1 ι κ_i |s_i| ρ"); ``decay``:
    ``"proportional"`` (default): K̇_i = −K_i |s_i| / (ι ρ), fast when s is near the
    boundary, slow at s ≈ 0; ``"exponential"``: K̇_i = −K_i / α. Both are integrated
    exactly (K ← K·exp(−rate·dt)), so K̂ never changes sign. K̂(0) = ``k0``.
    """

    w_bar: float = 1.0
    kp: float = 4.0
    kd: float = 4.0
    alpha: float = 0.3
    rho: float = 0.1
    lambda3: float = 4.0
    iota: float = 0.001
    k0: float = 0.0
    decay: str = "proportional"

    def __post_init__(self) -> None:
        check_fields(self, {"w_bar": POSITIVE, "kp": POSITIVE, "kd": POSITIVE, "alpha": POSITIVE,
                            "rho": POSITIVE, "lambda3": POSITIVE, "iota": POSITIVE,
                            "k0": NON_NEGATIVE})
        if self.decay not in DECAY_READINGS:
            raise ValueError(f"decay must be one of {DECAY_READINGS}, got {self.decay!r}")

    @classmethod
    def paper(cls) -> ATDCConfig:
        """Table 1 exactly (W̄ = 4), which violates the TDE condition on this arm."""
        return replace(cls(), w_bar=4.0)


# What the laws read: the numeric fields and the decay reading as a flag.
ATDCParams = record_type(ATDCConfig, "ATDCParams", derived=("decay_proportional",))


class ATDC(ControllerPolicy):
    """A3. The laws are ``controllers.laws.atdc_surface``, ``atdc_adapt`` (eq. 35) and
    ``atdc_law``; with a numba-backed nominal model each call is one compiled step
    (``controllers.laws.atdc_step``) calling the same laws."""

    config_class, params_class = ATDCConfig, ATDCParams

    def _derived_params(self):
        return {"decay_proportional": self.config.decay == "proportional"}

    def _compute_torque(self, obs, reset):
        if not self._compiled:
            return super()._compute_torque(obs, reset)
        out = np.empty((6, obs.shape[0], 3))
        atdc_step(obs, reset, *self._model_args, self._struct, self.dt, self.integral, self.gain,
                  self._qd_prev, self._started, out)
        s, gain, u_eq, u_r, tau, n_hat = out
        self.internals = {"s": s, "gain": gain, "u_eq": u_eq, "u_r": u_r, "torque": tau,
                          "n_hat": n_hat}
        return tau

    def _allocate(self, n):
        self.integral = np.zeros((n, 3))  # ∫e dt [rad·s]
        self.gain = np.zeros((n, 3))  # K̂ [rad/s²]
        self._qd_prev = np.zeros((n, 3))
        self._started = np.zeros(n, dtype=bool)

    def _reset(self, mask, m):
        self.integral[mask] = 0.0
        self.gain[mask] = self.config.k0
        self._started[mask] = False

    def _control(self, m: StepModel, reset):
        p, dt = self.params, self.dt
        e, ed = -m.e1, -m.e2
        self.integral = self.integral + dt * e
        s = atdc_surface(e, ed, self.integral, p)
        # Time-delay estimate of everything but W̄ p̈; on an episode's first step there is
        # no delayed sample yet, so the nominal bias ĥ stands in.
        qdd_prev = (m.qd - self._qd_prev) / dt
        n_hat = np.where(self._started[:, None], m.tau_prev - p.w_bar * qdd_prev, m.h)
        # Adaptive switching gain, updated with this step's s before it is used.
        big = np.linalg.norm(s, axis=-1, keepdims=True) >= p.rho
        self.gain = atdc_adapt(self.gain, np.abs(s), big, p, dt)
        a_eq, u_r = atdc_law(e, ed, s, self.gain, m.qdd_ref, p)
        u_eq = n_hat + a_eq
        tau = u_eq + u_r
        # In place: the compiled step (same arrays) and this path share the state.
        self._qd_prev[...] = m.qd
        self._started[:] = True
        self.internals = {"s": s, "gain": self.gain.copy(), "u_eq": u_eq, "u_r": u_r,
                          "torque": tau, "n_hat": n_hat}
        return tau
