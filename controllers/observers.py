"""The paper's disturbance observers, batched over environments.

Each estimates the lumped disturbance D (eq. 4, rad/s²) in v̇2 = Z u + B + D from the
nominal model, the applied torque and the measured state.

Discretisation: explicit Euler at the control period with the inputs of the previous
step held (zero-order hold), executed at the start of each call: the observation of step
k carries the torque applied in step k−1, and the observer advances from step k−1 to k
with that torque and the state measured at k−1. The positions measured at k−1 carry the
effect of D up to step k−2 (PyBullet's semi-implicit step: q_{k−1} = q_{k−2} + dt·q̇_{k−1}),
so a change of D first shows in the estimate two calls later (pinned by
tests/controllers/test_observers.py); the metrics compare D̂ of call k with D of step k−1, and the
observers' own lag (5–6 steps measured in closed loop) dominates either way. Stability at 1 ms is checked by the tests (the estimate stays
within a derived bound of the exact D for the whole 30 s episode).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers.base import StepModel
from controllers.config import NON_NEGATIVE, POSITIVE, check_fields, check_range
from controllers.laws import as_record, fxtdo_advance, record_type, tosmo_advance


@dataclass(frozen=True)
class TOSMOGains:
    """Gains of the third-order sliding-mode observers (Table 1).

    π1 [rad^(1/3)/s], π2 [rad^(2/3)/s²], π3 [rad/s³] > 0; ϱ ≥ 0 [1/s] (ϱ = 0 is the
    conventional TOSMO, Observer 1; the paper's modified TOSMO, Observer 3, has ϱ = 25).
    """

    pi1: float = 5.4288
    pi2: float = 9.486
    pi3: float = 22.0
    rho: float = 25.0

    def __post_init__(self) -> None:
        check_fields(self, {"pi1": POSITIVE, "pi2": POSITIVE, "pi3": POSITIVE, "rho": NON_NEGATIVE})

    @classmethod
    def from_bound(cls, bound: float, rho: float = 25.0) -> TOSMOGains:
        """Gains for a disturbance rate bound |Ḋ| ≤ L [rad/s³]: π1 = 2 L^(1/3),
        π2 = 1.5 (2L)^(1/2), π3 = 1.1 L (the paper's values are L = 20)."""
        bound = check_range("bound", bound, 0.0, low_open=True)
        return cls(2.0 * bound ** (1 / 3), 1.5 * (2.0 * bound) ** 0.5, 1.1 * bound, rho)


# The gains as the record the laws read (``controllers.laws.record_type``): pi1, pi2, pi3, rho.
TOSMOParams = record_type(TOSMOGains, "TOSMOParams")


@dataclass(frozen=True)
class FxTDOGains:
    """Gains of the fixed-time disturbance observer (Observer 2, eq. 30).

    The paper gives none. Defaults follow the super-twisting rule for a rate bound
    L = 20 rad/s³ (the bound behind the TOSMO gains, so the observers are compared on
    the same assumption): ξ2 · ½ = 1.1 L (the sign part of Ψ2 must dominate Ḋ), ξ1 = 2 √L;
    γ = 1 weights the fixed-time terms so that they take over for |v̄2| ≳ 1 rad/s.
    """

    xi1: float = 2.0 * 20.0**0.5
    xi2: float = 2.2 * 20.0
    gamma: float = 1.0

    def __post_init__(self) -> None:
        check_fields(self, {"xi1": POSITIVE, "xi2": POSITIVE, "gamma": NON_NEGATIVE})


FxTDOParams = record_type(FxTDOGains, "FxTDOParams")  # xi1, xi2, gamma


class _Observer:
    """Per-environment state and the zero-order-hold bookkeeping shared by the observers.

    Public state, one row per environment (``allocate(n)``): the estimates ``v1`` [rad],
    ``v2`` [rad/s], ``d_hat`` [rad/s²] (n, 3), and what was measured at the previous step,
    held for this one: ``q_prev`` [rad], ``qd_prev`` [rad/s] (n, 3), ``w_prev`` = Ŵ
    (n, 3, 3) [kg·m²], ``h_prev`` = ĥ (n, 3) [N·m]. A compiled step (A4's) may update
    these arrays in place; they are float64 and C-contiguous.
    """

    gains_class: type  # the typed gains (validated); ``params_class``: the laws' record of them
    params_class: type

    def __init__(self, dt: float, gains: TOSMOGains | FxTDOGains | None = None) -> None:
        self.dt = dt
        self.n = 0
        self.gains = gains or self.gains_class()
        self.params = as_record(self.params_class, self.gains)

    def allocate(self, n: int) -> None:
        self.n = n
        self.v1 = np.zeros((n, 3))  # estimated positions [rad]
        self.v2 = np.zeros((n, 3))  # estimated velocities [rad/s]
        self.d_hat = np.zeros((n, 3))  # estimated lumped disturbance [rad/s²]
        self.q_prev = np.zeros((n, 3))
        self.qd_prev = np.zeros((n, 3))
        self.w_prev = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        self.h_prev = np.zeros((n, 3))

    def step(self, m: StepModel, reset: NDArray, nominal: NDArray | None = None) -> NDArray:
        """Advance every slot from the previous step to this one, re-initialise the slots
        in ``reset`` (v̂1 = q, v̂2 = q̇, D̂ = 0), remember this step; return D̂ (n, 3).
        ``nominal``: this observer's ``nominal_acceleration(m)`` if already computed."""
        if m.q.shape[0] != self.n:
            self.allocate(m.q.shape[0])
            reset = np.ones(self.n, dtype=bool)
            nominal = None
        if nominal is None:
            nominal = self.nominal_acceleration(m)
        self._advance(nominal)
        if np.any(reset):
            r = reset[:, None]
            self.v1 = np.where(r, m.q, self.v1)
            self.v2 = np.where(r, m.qd, self.v2)
            self.d_hat = np.where(r, 0.0, self.d_hat)
        # Copies: m.q and m.qd are views of the caller's observation array, which a caller
        # may reuse for the next step.
        self.q_prev, self.qd_prev, self.w_prev, self.h_prev = m.q.copy(), m.qd.copy(), m.w, m.h
        return self.d_hat

    def nominal_acceleration(self, m: StepModel) -> NDArray:
        """Z u + B of the previous step, Ŵ⁻¹(u_{k−1} − ĥ_{k−1}) (n, 3) [rad/s²]: the same
        for every observer watching the same loop, so they can share one solve."""
        return np.linalg.solve(self.w_prev, (m.tau_prev - self.h_prev)[..., None])[..., 0]

    def _advance(self, nominal: NDArray) -> None:
        raise NotImplementedError


class TOSMO(_Observer):
    """Third-order sliding-mode observer on positions only (eq. 7; ϱ = 0 gives eq. 29).
    The law: ``controllers.laws.tosmo_advance``."""

    gains_class, params_class = TOSMOGains, TOSMOParams

    def _advance(self, nominal: NDArray) -> None:
        self.v1, self.v2, self.d_hat = tosmo_advance(self.q_prev, self.v1, self.v2, self.d_hat,
                                                     nominal, self.params, self.dt)


class FxTDO(_Observer):
    """Fixed-time disturbance observer on velocities (Observer 2, eq. 30).
    The law: ``controllers.laws.fxtdo_advance``."""

    gains_class, params_class = FxTDOGains, FxTDOParams

    def _advance(self, nominal: NDArray) -> None:
        self.v1, self.v2, self.d_hat = fxtdo_advance(self.q_prev, self.qd_prev, self.v2, self.d_hat,
                                                     nominal, self.params, self.dt)


def make_observer(kind: str, dt: float, gains: TOSMOGains | FxTDOGains | None = None) -> _Observer:
    """``"observer1"`` (TOSMO, ϱ = 0), ``"observer2"`` (FxTDO), ``"observer3"`` (modified TOSMO)."""
    if kind == "observer1":
        return TOSMO(dt, gains or TOSMOGains(rho=0.0))
    if kind == "observer2":
        return FxTDO(dt, gains)
    if kind == "observer3":
        return TOSMO(dt, gains)
    raise ValueError(f"observer kind must be one of ('observer1', 'observer2', 'observer3'), got {kind!r}")
