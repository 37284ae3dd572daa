"""Closed-loop tracking of A1–A4 and computed torque on the paper's setup (section 4.1).

Integration tests: the real PyBullet plant in DIRECT mode. The runs last 5 s (steady state
measured over 1.5–5 s, as the paper's split at 1.5 s), except A4's adaptive gain over a
full 30 s episode. Every bound is 3x (rounded up) a value measured on this setup, noted
beside it; the runs are deterministic.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pytest

import fara_gym  # noqa: F401  (registers FaraAT2-v0)
from controllers import (ATDC, FTSMC, NTSMC, AFxTSMC, AFxTSMCConfig, ATDCConfig,
                         ComputedTorque, FTSMCConfig)
from fara_gym.spaces import OBS

DT = 0.001
DURATION_S = 5.0
STEADY_FROM_S = 1.5


@dataclass
class Run:
    t: np.ndarray  # (n,) time after step k [s]
    error: np.ndarray  # (n, 3) info["tracking_error"] after step k [rad]
    torque: np.ndarray  # (n, 3) info["applied_torque"] [N·m]
    clipped: np.ndarray  # (n, 3) info["action_clipped"]
    e1_seen: np.ndarray  # (n, 3) e1 = q − q_d of the observation the controller acted on
    internals: dict[str, np.ndarray]  # (n, 3) per recorded key
    termination_reason: str  # "" if the run did not terminate
    terminated_at_s: float | None

    def steady_rmse(self) -> np.ndarray:
        e = self.error[self.t > STEADY_FROM_S]
        return np.sqrt(np.mean(e**2, axis=0))


def _rollout(cls, config=None, duration=DURATION_S, record=(), **env_kwargs) -> Run:
    env = gym.make("FaraAT2-v0", **env_kwargs)
    try:
        controller = cls.from_env(env, **({} if config is None else {"config": config}))
        obs, _ = env.reset(seed=0)
        n = int(round(duration / DT))
        error, torque, e1_seen = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        clipped = np.zeros((n, 3), dtype=bool)
        internals = {key: np.zeros((n, 3)) for key in record}
        reason, stop = "", None
        for k in range(n):
            e1_seen[k] = obs[OBS.q] - obs[OBS.q_ref]
            action, _ = controller.predict(obs, episode_start=np.array([k == 0]))
            for key in record:
                internals[key][k] = controller.internals[key][0]
            obs, _, terminated, truncated, info = env.step(action)
            error[k], torque[k], clipped[k] = (info["tracking_error"], info["applied_torque"],
                                               info["action_clipped"])
            if terminated:
                reason, stop = info["termination_reason"], info["time"]
                n = k + 1
                break
            assert not truncated or k == n - 1
        t = np.arange(1, n + 1) * DT
        return Run(t, error[:n], torque[:n], clipped[:n], e1_seen[:n],
                   {key: v[:n] for key, v in internals.items()}, reason, stop)
    finally:
        env.close()


@functools.lru_cache(maxsize=None)
def _paper_run(label: str) -> Run:
    """The 5 s runs shared by several tests (0.7–1.1 s wall each)."""
    cls = {"A1": FTSMC, "A2": NTSMC, "A3": ATDC, "A4": AFxTSMC, "CT": ComputedTorque}[label]
    record = {"A4": ("upsilon",)}.get(label, ())
    return _rollout(cls, record=record)


# Steady-state RMSE of e1 over 1.5–5 s [rad], measured on the printed plant
# (plant="as_printed"); on the default plant ("identified") every label but A3 stays inside
# these bounds (measured), and A3 is [1.33e-2, 3.16e-2, 1.01e-2], hence A3's joint-2 bound:
#   CT [1.03e-2, 5.19e-2, 1.00e-1]   A1 [1.04e-4, 3.69e-4, 8.13e-4]
#   A2 [3.81e-5, 8.19e-5, 2.47e-4]   A3 [1.36e-2, 7.90e-3, 1.02e-2]
#   A4 [1.12e-7, 2.35e-7, 3.53e-5]
# (Over 1.5–10 s the owner measured A1 [1.2e-4, 2.6e-4, 6.1e-4], A2 [3.4e-5, 5.7e-5,
# 1.7e-4], A3 [8.7e-3, 5.5e-3, 6.6e-3], A4 [4.4e-7, 5.6e-7, 2.3e-5], CT [1.4e-2, 3.8e-2,
# 7.8e-2]: the same orders.) Bounds: 3x, rounded up.
STEADY_BOUND = {
    "CT": [3.1e-2, 1.6e-1, 3.1e-1],
    "A1": [3.2e-4, 1.2e-3, 2.5e-3],
    "A2": [1.2e-4, 2.5e-4, 7.5e-4],
    "A3": [4.1e-2, 9.5e-2, 3.1e-2],  # joint 2: 3x the default plant's 3.16e-2
    "A4": [3.4e-7, 7.1e-7, 1.1e-4],
}


@pytest.mark.parametrize("label", list(STEADY_BOUND))
def test_steady_state_tracking(label):
    run = _paper_run(label)
    assert run.termination_reason == ""
    assert np.all(np.isfinite(run.torque))
    assert not run.clipped.any()  # the 1000 N·m limit is never reached (peak 319 N·m, A1)
    assert np.all(run.steady_rmse() <= STEADY_BOUND[label]), run.steady_rmse()


def test_a4_beats_a1_and_a2_on_joints_1_and_2():
    """The paper's main claim, with a tenfold margin required. Measured ratios of steady
    RMSE: A1/A4 [934, 1569], A2/A4 [340, 348] on joints 1, 2. (Not on joint 3, where
    Observer 3 lags while D changes faster than its L = 20 rad/s³: A2/A4 = 7.0 there.)"""
    a4 = _paper_run("A4").steady_rmse()[:2]
    for other in ("A1", "A2"):
        assert np.all(_paper_run(other).steady_rmse()[:2] >= 10.0 * a4), other


@pytest.mark.slow
def test_a4_adaptive_gain_stays_positive_over_a_full_episode():
    """θ̂ > 0 at every step of 30 s (3.5 s wall). The decay branch multiplies θ̂ by
    exp(−rate·dt) < 1, so it can shrink but not cross zero; measured min [2.1e-14, 1.9e-14,
    2.7e-7] (θ̂ decays like e^(−t) on joints 1, 2 once |s| < ρ_res). The paper's shape:
    it rises during the transient (measured peak [0.19, 0.17, 0.25] > θ(0) = 0.1) and
    then decays (measured final [2.1e-14, 1.9e-14, 6.5e-4])."""
    run = _rollout(AFxTSMC, duration=30.0, record=("gain",))
    gain = run.internals["gain"]
    assert run.termination_reason == "" and len(gain) == 30_000
    theta0 = AFxTSMCConfig().theta0
    assert np.all(gain > 0.0)
    assert np.all(gain.max(axis=0) > theta0)
    assert np.all(gain[-1] < theta0)
    assert np.all(np.isfinite(run.torque)) and not run.clipped.any()


def test_atdc_with_the_paper_w_bar_diverges():
    """ATDCConfig.paper() (W̄ = 4 > 2 λ_min(W), violating the TDE condition) loses the
    arm: with the default bounds the env terminates at ~7.1 s (|q| > 2π); with
    max_velocity = 5 rad/s it terminates at 0.222 s (measured). The default W̄ = 1 peaks at
    0.47 rad/s over 8 s (measured), 10x below that bound, and does not terminate."""
    # On the printed plant, where 2 λ_min(W) is 1.3–1.6. On the default plant it is 3.0–3.2
    # and W̄ = 4 does not diverge within 30 s (0.3 rad of joint-3 error instead: checked in
    # tests/fara_app/test_reproduction_claims.py on the stored reproduction).
    paper = _rollout(ATDC, ATDCConfig.paper(), duration=2.0, max_velocity=5.0, plant="as_printed")
    assert "max_velocity" in paper.termination_reason
    assert paper.terminated_at_s <= 1.0  # measured 0.222 s; 4.5x
    default = _rollout(ATDC, ATDCConfig(), duration=2.0, max_velocity=5.0, plant="as_printed")
    assert default.termination_reason == ""


# ---------------------------------------------------------------------- guards
def test_afxtsmc_upsilon_floor_barely_changes_the_steady_state():
    """The floor on |Υ| in S⁻¹ is active most of the time in steady state (measured: |Υ|
    < 1e-3 at 90 %, 92 %, 74 % of the steps per joint), yet lowering it from 1e-3 to 3e-4
    changes the steady RMSE by a factor [1.19, 0.73, 1.17] (measured, 3e-4 over 1e-3;
    [1.12e-7, 2.35e-7, 3.53e-5] -> [1.33e-7, 1.72e-7, 4.13e-5] rad; the owner saw 4.4e-7
    -> 5.4e-7 on joint 1 over 10 s). Bound: within 4x either way (~3x the largest
    measured deviation, 1/0.73 = 1.37)."""
    base = _paper_run("A4")
    assert np.all(np.mean(np.abs(base.internals["upsilon"]) < 1e-3, axis=0) > 0.5)
    lower = _rollout(AFxTSMC, AFxTSMCConfig(upsilon_floor=3e-4))
    assert lower.termination_reason == "" and not lower.clipped.any()
    ratio = lower.steady_rmse() / base.steady_rmse()
    assert np.all((ratio >= 1 / 4) & (ratio <= 4)), ratio


def test_ftsmc_e_floor_changes_nothing():
    """On the printed plant |e1| never comes near the floor (measured min |e1| seen by the
    controller ≥ 3.1e-8 rad over 5 s, 31x above 1e-9), so 1e-9 and 1e-12 give bitwise
    identical runs. (On the default plant one step passes within 9.1e-10 rad of
    the reference, measured, so the floor acts there once: not tested for identity.)"""
    base = _rollout(FTSMC, plant="as_printed")
    assert np.abs(base.e1_seen).min() > 1e-9
    lower = _rollout(FTSMC, FTSMCConfig(e_floor=1e-12), plant="as_printed")
    np.testing.assert_array_equal(lower.torque, base.torque)
    np.testing.assert_array_equal(lower.error, base.error)
