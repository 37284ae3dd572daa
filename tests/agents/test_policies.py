"""agents.policies: the residual policies start at a zero mean action and train with
SB3's own optimiser and ``evaluate_actions``."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")  # the rl extra: a core install skips this file
pytest.importorskip("stable_baselines3")

from agents.policies import ResidualPPOPolicy  # noqa: E402


def test_residual_ppo_policy_uses_sb3s_adam_and_evaluate_actions():
    import gymnasium as gym
    from stable_baselines3.common.policies import ActorCriticPolicy

    obs_space = gym.spaces.Box(-np.inf, np.inf, shape=(18,), dtype=np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    policy = ResidualPPOPolicy(obs_space, act_space, lambda _: 3e-4, net_arch=[64, 64])
    assert type(policy.optimizer) is torch.optim.Adam
    assert policy.optimizer.defaults["eps"] == 1e-5  # SB3's for Adam
    assert ResidualPPOPolicy.evaluate_actions is ActorCriticPolicy.evaluate_actions
    mean = policy.get_distribution(torch.ones(4, 18)).distribution.mean
    assert torch.equal(mean, torch.zeros(4, 3))
