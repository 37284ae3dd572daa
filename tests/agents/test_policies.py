"""agents.policies: the residual policies start at a zero mean action and train with
SB3's own optimiser (torch's Adam, its multi-tensor step) and ``evaluate_actions``."""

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
    assert policy.optimizer.defaults["foreach"] is True
    assert ResidualPPOPolicy.evaluate_actions is ActorCriticPolicy.evaluate_actions
    mean = policy.get_distribution(torch.ones(4, 18)).distribution.mean
    assert torch.equal(mean, torch.zeros(4, 3))


def test_the_multi_tensor_adam_is_the_per_tensor_adam_bit_for_bit():
    # ResidualPPOPolicy's default foreach=True changes how torch loops, not what it
    # computes: 40 steps with changing learning rates and gradients over eight orders of
    # magnitude give the per-tensor step's parameters and state byte for byte.
    g = torch.Generator().manual_seed(0)
    shapes = [(64, 18), (64,), (64, 64), (64,), (3, 64), (3,), (1, 64), (1,), (3,)]
    ours = [torch.nn.Parameter(torch.randn(s, generator=g)) for s in shapes]
    theirs = [torch.nn.Parameter(p.detach().clone()) for p in ours]
    opt_a = torch.optim.Adam(ours, lr=3e-4, eps=1e-5, foreach=True)
    opt_b = torch.optim.Adam(theirs, lr=3e-4, eps=1e-5, foreach=False)
    for k in range(40):
        for pa, pb in zip(ours, theirs):
            grad = torch.randn(pa.shape, generator=g) * 10.0 ** float(k % 9 - 6)
            pa.grad, pb.grad = grad.clone(), grad.clone()
        for opt in (opt_a, opt_b):
            opt.param_groups[0]["lr"] = 3e-4 * (1.0 - k / 50)
            opt.step()
        for a, b in zip([*ours, *_moments(opt_a)], [*theirs, *_moments(opt_b)]):
            assert a.detach().numpy().tobytes() == b.detach().numpy().tobytes(), k


def _moments(opt):
    return [st[key] for st in opt.state.values() for key in ("exp_avg", "exp_avg_sq")]
