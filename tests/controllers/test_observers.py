"""The three disturbance observers (``controllers/observers.py``).

Unit tests feed them a synthetic plant with a known smooth D(t) (no PyBullet); the
integration tests run Example 1 of the paper: a conventional SMC on the paper's setup
with Observers 1, 2, 3 beside it, compared with the env's exact lumped disturbance.

Alignment. ``info["lumped_disturbance"]`` of step k is D_k = q̈_k − Ŵ⁻¹(τ_k − ĥ_k), the
acceleration mismatch while τ_k (the torque chosen from observation k) is applied. The
observer's D̂_k, returned by the call that receives observation k, is compared with
D_{k−1} (the previous step), as the module docstring says. Measured:
- exactly (``test_estimate_is_two_steps_behind_the_plant``): D̂_k depends on D_0 … D_{k−2}
  only. The call for observation k advances the observer with the state measured at k−1
  (not q_k), so a change of D at step j first shows in D̂_{j+2}: the information in the
  estimate is two samples old, one more than the docstring's "describes D at step k−1".
- in closed loop the observers' own lag dominates: over 1–5 s the RMS of D̂_k − D_{k−j}
  is smallest at j = 5 (Obs. 2, 0.039 rad/s² against 0.046 at j = 1) and j = 6 (Obs. 3,
  0.054 against 0.064), and still falls at j = 7 for Obs. 1. The bounds below carry 3x
  margins, far more than the choice of j moves them.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pytest

import fara_gym  # noqa: F401  (registers FaraAT2-v0)
from controllers import ConventionalSMC, FxTDO, StepModel, TOSMO, TOSMOGains, make_observer

OBSERVERS = ("observer1", "observer2", "observer3")
DT = 0.001


# ====================================================================== synthetic plant
# v̇2 = Ŵ⁻¹(u − ĥ) + D(t), integrated like PyBullet (semi-implicit Euler), with a
# nominal model that the observer knows exactly, so that D is the only unknown.
W_SYNTH = np.array([[2.0, 0.3, 0.1], [0.3, 1.0, 0.2], [0.1, 0.2, 0.5]])  # kg·m², SPD


def _h_synth(q, qd):
    return np.stack([3.0 * np.sin(q[:, 0]), 2.0 * np.cos(q[:, 1]) + 0.5 * qd[:, 1],
                     1.0 + 0.2 * qd[:, 2]], axis=-1)


def _d_synth(t):
    """Smooth D(t) [rad/s²], |Ḋ| ≤ 2.6 rad/s³, well inside the gains' L = 20."""
    return np.array([1.5 * np.sin(t), -2.0 * np.cos(1.3 * t), 0.8 * np.sin(2.0 * t) + 0.5])


def _run_synthetic(observer, duration: float, impulse_step: int | None = None):
    """D̂_k (n, 3) returned for observation k, D_k (n, 3) applied in step k, and the
    observer's velocity estimate v̂2 after call k (n, 3)."""
    n = int(round(duration / DT))
    q, qd, tau_prev = np.array([[0.2, -0.1, 0.3]]), np.zeros((1, 3)), np.zeros((1, 3))
    w = W_SYNTH[None]
    d_hat, d_true, v2 = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    zeros = np.zeros((1, 3))
    for k in range(n):
        h = _h_synth(q, qd)
        m = StepModel(q=q, qd=qd, e1=zeros, e2=zeros, qdd_ref=zeros, w=w, h=h,
                      tau_prev=tau_prev, time=np.array([k * DT]))
        d_hat[k] = observer.step(m, np.array([k == 0]))
        v2[k] = observer.v2
        tau = np.array([[5.0 * np.sin(k * DT), 3.0 + np.cos(2.0 * k * DT), 1.0]])  # N·m
        d = _d_synth(k * DT)
        if k == impulse_step:
            d = d + 1.0
        d_true[k] = d
        qdd = np.linalg.solve(w, (tau - h)[..., None])[..., 0] + d
        qd = qd + DT * qdd
        q = q + DT * qd
        tau_prev = tau
    return d_hat, d_true, v2


# Measured max |D̂_k − D_{k−1}| over 1–5 s: Observer 1 0.097, Observer 2 0.043,
# Observer 3 0.088 rad/s² (the floor is the discrete sign term: D̂ moves by π3·dt = 0.022
# per step around D). Bounds: ~3x. Before 1 s the initial error (D̂(0) = 0 against
# |D(0)| = 2) has decayed below 0.1 by 0.36 s (Obs. 1), 0.09 s (Obs. 2), 0.14 s (Obs. 3).
SYNTH_BOUND = {"observer1": 0.3, "observer2": 0.15, "observer3": 0.3}


@pytest.mark.parametrize("name", OBSERVERS)
def test_observers_converge_on_a_synthetic_plant(name):
    d_hat, d_true, _ = _run_synthetic(make_observer(name, DT), 5.0)
    t = np.arange(1, len(d_hat)) * DT
    err = d_hat[1:] - d_true[:-1]
    assert np.all(np.isfinite(err))
    assert np.abs(err[t >= 1.0]).max() <= SYNTH_BOUND[name]
    # It did have to converge: D̂ starts at 0 against |D(0)| = 2 rad/s².
    np.testing.assert_array_equal(d_hat[0], np.zeros(3))
    assert np.abs(err[0]).max() > 5 * SYNTH_BOUND[name]


@pytest.mark.parametrize("name", OBSERVERS)
def test_estimate_is_two_steps_behind_the_plant(name):
    """A unit change of D at step 100 alone (see the module docstring): nothing in the
    observer changes before call 102; its state v̂2 changes at call 102 for every
    observer, and so does D̂ for Observers 2 and 3. (Observer 1's D̂ integrates only
    sign(v̄1), which the 1e-6 rad the kick adds to q flips a few calls later: measured 107.)"""
    base, _, base_v2 = _run_synthetic(make_observer(name, DT), 0.2)
    kicked, _, kicked_v2 = _run_synthetic(make_observer(name, DT), 0.2, impulse_step=100)
    d_hat_changed = np.flatnonzero(np.any(base != kicked, axis=1))
    v2_changed = np.flatnonzero(np.any(base_v2 != kicked_v2, axis=1))
    assert v2_changed[0] == 102
    if name == "observer1":
        assert d_hat_changed[0] >= 102
    else:
        assert d_hat_changed[0] == 102


def test_tosmo_reset_restarts_only_the_marked_slots():
    """A batch of two slots; slot 0 is re-initialised mid-run and then matches a fresh
    observer started there, while slot 1 carries on as if nothing happened."""
    rng = np.random.default_rng(0)
    n, reset_at = 300, 150
    q = np.cumsum(rng.normal(0, 1e-4, (n, 2, 3)), axis=0)
    qd = rng.normal(0, 0.1, (n, 2, 3))
    tau = rng.normal(0, 5.0, (n, 2, 3))
    w = np.broadcast_to(W_SYNTH, (2, 3, 3))

    def model(k, rows):
        return StepModel(q=q[k, rows], qd=qd[k, rows], e1=q[k, rows], e2=qd[k, rows],
                         qdd_ref=q[k, rows], w=w[rows], h=_h_synth(q[k, rows], qd[k, rows]),
                         tau_prev=tau[k, rows], time=np.full(len(rows), k * DT))

    batch, fresh0, alone1 = TOSMO(DT), TOSMO(DT), TOSMO(DT)
    for k in range(n):
        reset = np.array([k in (0, reset_at), k == 0])
        out = batch.step(model(k, [0, 1]), reset).copy()
        one = alone1.step(model(k, [1]), np.array([k == 0]))
        np.testing.assert_array_equal(out[1], one[0])
        if k == reset_at:
            np.testing.assert_array_equal(out[0], np.zeros(3))  # D̂ = 0 at a reset
            np.testing.assert_array_equal(batch.v1[0], q[k, 0])  # v̂1 = q
            np.testing.assert_array_equal(batch.v2[0], qd[k, 0])  # v̂2 = q̇
        if k >= reset_at:
            ref = fresh0.step(model(k, [0]), np.array([k == reset_at]))
            np.testing.assert_array_equal(out[0], ref[0])


def test_fxtdo_and_tosmo_types():
    assert isinstance(make_observer("observer2", DT), FxTDO)
    assert isinstance(make_observer("observer3", DT), TOSMO)
    assert make_observer("observer3", DT, TOSMOGains.from_bound(40.0)).gains.pi3 == pytest.approx(44.0)


# ====================================================================== Example 1
@dataclass
class Example1:
    t: np.ndarray  # (n,) time of observation k [s]
    d_hat: dict[str, np.ndarray]  # D̂_k (n, 3) per observer [rad/s²]
    d: np.ndarray  # D_k (n, 3), info["lumped_disturbance"] of step k [rad/s²]

    def errors(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Times t_k and D̂_k − D_{k−1} (n − 1, 3) for k = 1 … n − 1."""
        return self.t[1:], self.d_hat[name][1:] - self.d[:-1]


def _run_example1(duration: float) -> Example1:
    env = gym.make("FaraAT2-v0")  # the paper's setup
    try:
        smc = ConventionalSMC.from_env(env)
        obs, _ = env.reset(seed=0)
        n = int(round(duration / DT))
        d_hat = {name: np.zeros((n, 3)) for name in OBSERVERS}
        d = np.zeros((n, 3))
        for k in range(n):
            action, _ = smc.predict(obs, episode_start=np.array([k == 0]))
            for name in OBSERVERS:
                d_hat[name][k] = smc.internals[f"d_hat_{name}"]
            obs, _, terminated, truncated, info = env.step(action)
            assert not terminated and not info["action_clipped"].any()
            assert not truncated or k == n - 1  # the 30 s time limit ends the last step
            d[k] = info["lumped_disturbance"]
        return Example1(np.arange(n) * DT, d_hat, d)
    finally:
        env.close()


@pytest.fixture(scope="module")
def example1() -> Example1:
    return _run_example1(5.0)  # 2 s wall


def test_example1_lumped_disturbance_is_smooth(example1):
    """What the comparison relies on (``SMCConfig.boundary_layer``): D contains −0.15× the
    commanded acceleration, so a bare sign(s) made D itself jump by 2·0.15·k = 9 rad/s²
    every step (measured before the boundary layer: max steps 9.01–9.05), which no
    observer follows. With sat(s/φ), measured max |D_k − D_{k−1}| after 0.15 s on the
    default plant: [0.0029, 0.0043, 0.0087] rad/s² per joint (on the printed plant after
    0.1 s: [0.0026, 0.012, 0.037]); bound 0.15 (4x the printed plant's largest). From 0.15 s:
    on the default plant joint 2 starts 0.5 rad off its reference and its sat(s/φ) leaves
    saturation at ~0.12 s (a step of 0.20 at 0.1 s, measured)."""
    steps = np.abs(np.diff(example1.d, axis=0))[example1.t[1:] >= 0.15]
    assert steps.max() <= 0.15


# Converged from (measured): Observers 2 and 3 from 1 s; Observer 1's joint-3 estimate
# is still off by 1.0 rad/s² at 2.08 s and settles by 2.3 s, so from 2.5 s.
CONVERGED_S = {"observer1": 2.5, "observer2": 1.0, "observer3": 1.0}
# Measured max |D̂_k − D_{k−1}| per joint after convergence, over 0–5 s [rad/s²]:
#   Obs. 1 [0.093, 0.092, 0.096], Obs. 2 [0.044, 0.049, 0.304], Obs. 3 [0.083, 0.088, 0.352].
# Joints 1, 2 sit at the discrete floor of the sign term (π3·dt = 0.022 per step); joint 3
# lags while its D changes faster than the gains' L = 20 rad/s³ (up to 37 rad/s³, 1.5–2.3 s).
# Bounds: 0.3 (3.1x the worst of joints 1, 2 and of Obs. 1's joint 3), 1.2 on joint 3 (3.4x).
ERROR_BOUND = np.array([0.3, 0.3, 1.2])


@pytest.mark.parametrize("name", OBSERVERS)
def test_observer_error_after_convergence(example1, name):
    t, err = example1.errors(name)
    assert np.all(np.isfinite(err))
    after = t >= CONVERGED_S[name]
    assert np.all(np.abs(err[after]).max(axis=0) <= ERROR_BOUND)
    # Not vacuous: the estimate starts at 0 against |D| up to 4.5–8.4 rad/s² (0–0.5 s).
    assert np.all(np.abs(err[t < 0.5]).max(axis=0) > ERROR_BOUND)


def test_observer3_converges_faster_than_observer1(example1):
    """The paper's claim, over the first second, on every joint. Measured RMS of
    D̂_k − D_{k−1} over 0–1 s: Obs. 1 [1.155, 0.739, 3.921], Obs. 3 [0.932, 0.645, 1.805]
    rad/s² (Obs. 3 lower by 19 %, 13 %, 54 %). (Observer 2, [0.871, 0.605, 1.774], is
    lower still on every joint: the paper's "Observer 3 fastest" does not hold against
    this FxTDO's gains, which the paper does not give.)"""
    t, err1 = example1.errors("observer1")
    _, err3 = example1.errors("observer3")
    first = t <= 1.0
    rms1 = np.sqrt(np.mean(err1[first] ** 2, axis=0))
    rms3 = np.sqrt(np.mean(err3[first] ** 2, axis=0))
    assert np.all(rms3 < rms1)


@pytest.mark.slow
def test_observers_stay_bounded_over_a_full_episode():
    """The observers' docstring promises stability at 1 ms over the whole 30 s episode
    (7 s wall). Measured max |D̂_k − D_{k−1}| after convergence over 0–30 s: joints 1, 2
    ≤ 0.099 for every observer; joint 3 1.49 (Obs. 1, 3), 1.15 (Obs. 2), in 10–30 s where
    its D changes faster than L again. Bounds: 0.3 (3x) and 4.5 (3x)."""
    run = _run_example1(30.0)
    for name in OBSERVERS:
        t, err = run.errors(name)
        assert np.all(np.isfinite(err)), name
        worst = np.abs(err[t >= CONVERGED_S[name]]).max(axis=0)
        assert np.all(worst <= [0.3, 0.3, 4.5]), (name, worst)
