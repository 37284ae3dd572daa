"""Each of the agent's small wrappers alone, on the bare env."""

from __future__ import annotations

import numpy as np
import pytest

from agents.wrappers import (LOG_ERROR_FLOOR, ActionRepeat, AgentObservation, ResidualAction,
                             RewardShaping, TorqueAction, agent_features)
from controllers import AFxTSMC
from fara_gym.env import FaraAT2Env
from fara_gym.experiments.rollout import rollout


def test_action_repeat_sums_rewards_and_records_substeps():
    plain, env = FaraAT2Env(), ActionRepeat(FaraAT2Env(), action_repeat=4)
    plain.reset(seed=0), env.reset(seed=0)
    a = np.array([0.01, -0.02, 0.005])
    steps = [plain.step(a) for _ in range(4)]
    _, reward, _, _, info = env.step(a)
    total = 0.0
    for s in steps:
        total += s[1]
    assert reward == total  # the same floats summed in the same order
    np.testing.assert_array_equal(info["substeps"]["tracking_error"], [s[4]["tracking_error"] for s in steps])
    np.testing.assert_array_equal(info["substeps"]["applied_torque"], [s[4]["applied_torque"] for s in steps])
    plain.close(), env.close()


def test_action_repeat_stops_at_the_end_of_the_episode():
    env = ActionRepeat(FaraAT2Env(episode_length_s=0.003), action_repeat=5)
    env.reset(seed=0)
    _, _, terminated, truncated, info = env.step(np.zeros(3))
    assert truncated and not terminated and info["substeps"]["tracking_error"].shape == (3, 3)
    env.close()
    for bad in (0, 2.0, True, -1):
        with pytest.raises(ValueError, match="action_repeat"):
            ActionRepeat(FaraAT2Env(), action_repeat=bad)


def test_reward_shaping_adds_its_two_terms_per_step():
    plain, env = FaraAT2Env(), RewardShaping(FaraAT2Env(), action_penalty=0.5, log_error_weight=0.1)
    plain.reset(seed=0), env.reset(seed=0)
    a = np.array([0.3, -2.0, 0.1])  # the penalty uses the clipped action, as the env applies it
    _, r0, _, _, info0 = plain.step(a)
    _, r, _, _, info = env.step(a)
    clipped = np.clip(a, -1, 1)
    log_term = -0.1 * np.sum(np.log10(1 + np.abs(info0["tracking_error"]) / LOG_ERROR_FLOOR))
    assert info["reward_action_penalty"] == -0.5 * float(clipped @ clipped)
    assert info["reward_log_error"] == pytest.approx(log_term, rel=1e-15)  # same formula
    assert r == r0 + info["reward_action_penalty"] + info["reward_log_error"]
    with pytest.raises(ValueError, match="action_penalty"):
        RewardShaping(FaraAT2Env(), action_penalty=-1.0)
    plain.close(), env.close()


def test_torque_action_applies_scale_times_action():
    env = TorqueAction(FaraAT2Env(), scale=[100.0, 300.0, 150.0])
    env.reset(seed=0)
    info = env.step(np.array([0.5, -1.5, 0.2]))[4]
    # scale·a [N·m] → a/τ_max → ×τ_max in the env: equal up to that division's rounding.
    np.testing.assert_allclose(info["applied_torque"], [50.0, -300.0, 30.0], rtol=1e-15)
    assert np.array_equal(env.base_torque, np.zeros(3))
    env.close()


def test_residual_action_alone_with_zero_action_is_the_base_controller():
    bare = FaraAT2Env()
    ref = rollout(bare, AFxTSMC.from_env(bare), 0.2)
    bare.close()
    env = ResidualAction(FaraAT2Env(), base="A4", hide_residual=True, residual_space="decoupled",
                         gate_error=1e-3)
    env.reset(seed=0)
    torques = [env.step(np.zeros(3))[4]["applied_torque"] for _ in range(200)]
    np.testing.assert_array_equal(torques, ref["u"])  # bit for bit: an exact 0 added
    env.close()
    with pytest.raises(RuntimeError, match="reset"):
        ResidualAction(FaraAT2Env()).step(np.zeros(3))


def test_agent_observation_reads_the_base_torque_below_it():
    inner = ResidualAction(FaraAT2Env(), base="A4", scale=10.0)
    env = AgentObservation(inner, scale=10.0)
    obs, _ = env.reset(seed=0)
    bare = FaraAT2Env()
    raw, _ = bare.reset(seed=0)
    np.testing.assert_array_equal(obs, agent_features(raw, inner.base_torque, np.full(3, 10.0)))
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    obs2 = env.step(np.zeros(3))[0]
    assert obs2.shape == (20,) and not np.array_equal(obs2, obs)
    env.close(), bare.close()
