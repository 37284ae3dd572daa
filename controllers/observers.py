"""The paper's disturbance observers, batched over environments.

Each estimates the lumped disturbance D (eq. 4, rad/s²) in v̇2 = Z u + B + D from the
nominal model, the applied torque and the measured state.

Discretisation: explicit Euler at the control period with the inputs of the previous
step held (zero-order hold), executed at the start of each call: the observation of step
k carries the torque applied in step k−1, and the observer advances from step k−1 to k
with that torque and the state measured at k−1. The positions measured at k−1 carry the
effect of D up to step k−2 (PyBullet's semi-implicit step: q_{k−1} = q_{k−2} + dt·q̇_{k−1}),
so a change of D first shows in the estimate two calls later (pinned by
tests/test_observers.py); the metrics compare D̂ of call k with D of step k−1, and the
observers' own lag (5–6 steps measured in closed loop) dominates either way. Stability at 1 ms is checked by the tests (the estimate stays
within a derived bound of the exact D for the whole 30 s episode).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers._math import spow
from controllers.base import StepModel
from controllers.config import NON_NEGATIVE, POSITIVE, check_fields, check_range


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


class _Observer:
    """Per-environment state and the zero-order-hold bookkeeping shared by the observers."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.n = 0

    def allocate(self, n: int) -> None:
        self.n = n
        self.v1 = np.zeros((n, 3))  # estimated positions [rad]
        self.v2 = np.zeros((n, 3))  # estimated velocities [rad/s]
        self.d_hat = np.zeros((n, 3))  # estimated lumped disturbance [rad/s²]
        self._q = np.zeros((n, 3))
        self._qd = np.zeros((n, 3))
        self._w = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        self._h = np.zeros((n, 3))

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
        self._q, self._qd, self._w, self._h = m.q.copy(), m.qd.copy(), m.w, m.h
        return self.d_hat

    def nominal_acceleration(self, m: StepModel) -> NDArray:
        """Z u + B of the previous step, Ŵ⁻¹(u_{k−1} − ĥ_{k−1}) (n, 3) [rad/s²]: the same
        for every observer watching the same loop, so they can share one solve."""
        return np.linalg.solve(self._w, (m.tau_prev - self._h)[..., None])[..., 0]

    def _advance(self, nominal: NDArray) -> None:
        raise NotImplementedError


class TOSMO(_Observer):
    """Third-order sliding-mode observer on positions only (eq. 7; ϱ = 0 gives eq. 29).

    With v̄1 = p − v̂1:
        v̂̇1 = π1 [v̄1]^(2/3) + ϱ v̄1 + v̂2
        v̂̇2 = Z u + B + π2 [v̄1]^(1/3) + ϱ (v̂̇1 − v̂2) + D̂
        D̂̇  = π3 sign(v̄1)
    """

    def __init__(self, dt: float, gains: TOSMOGains | None = None) -> None:
        super().__init__(dt)
        self.gains = gains or TOSMOGains()

    def _advance(self, nominal: NDArray) -> None:
        g, dt = self.gains, self.dt
        err = self._q - self.v1
        v1_dot = g.pi1 * spow(err, 2.0 / 3.0) + g.rho * err + self.v2
        v2_dot = nominal + g.pi2 * spow(err, 1.0 / 3.0) + g.rho * (v1_dot - self.v2) + self.d_hat
        d_dot = g.pi3 * np.sign(err)
        self.v1 = self.v1 + dt * v1_dot
        self.v2 = self.v2 + dt * v2_dot
        self.d_hat = self.d_hat + dt * d_dot


class FxTDO(_Observer):
    """Fixed-time disturbance observer on velocities (eq. 30), v̄2 = ṗ − v̂2:

        v̂̇2 = Z u + B + D̂ + ξ1 Ψ1(v̄2),  D̂̇ = ξ2 Ψ2(v̄2)
        Ψ1(x) = [x]^(1/2) + γ [x]^(3/2),  Ψ2(x) = ½ [x]^0 + 2γ x + (3/2) γ² [x]^2
    """

    def __init__(self, dt: float, gains: FxTDOGains | None = None) -> None:
        super().__init__(dt)
        self.gains = gains or FxTDOGains()

    def _advance(self, nominal: NDArray) -> None:
        g, dt = self.gains, self.dt
        err = self._qd - self.v2
        psi1 = spow(err, 0.5) + g.gamma * spow(err, 1.5)
        psi2 = 0.5 * np.sign(err) + 2.0 * g.gamma * err + 1.5 * g.gamma**2 * spow(err, 2.0)
        self.v1 = self._q + dt * self._qd  # not part of eq. 30; kept for a uniform interface
        self.v2 = self.v2 + dt * (nominal + self.d_hat + g.xi1 * psi1)
        self.d_hat = self.d_hat + dt * g.xi2 * psi2


def make_observer(kind: str, dt: float, gains: TOSMOGains | FxTDOGains | None = None) -> _Observer:
    """``"observer1"`` (TOSMO, ϱ = 0), ``"observer2"`` (FxTDO), ``"observer3"`` (modified TOSMO)."""
    if kind == "observer1":
        return TOSMO(dt, gains or TOSMOGains(rho=0.0))
    if kind == "observer2":
        return FxTDO(dt, gains)
    if kind == "observer3":
        return TOSMO(dt, gains)
    raise ValueError(f"observer kind must be one of ('observer1', 'observer2', 'observer3'), got {kind!r}")
