"""agents.policies.ExactAdam, the residual PPO policy's optimiser: torch.optim.Adam's
numbers bit for bit (parameters and state, byte for byte), alone and through PPO's
training (same seed, same weights); ResidualPPOPolicy.evaluate_actions: SB3's values,
log-likelihoods, entropies and gradients bit for bit."""

from __future__ import annotations

import copy

import numpy as np
import pytest

torch = pytest.importorskip("torch")  # the rl extra: a core install skips this file
pytest.importorskip("stable_baselines3")

from agents.policies import ExactAdam, ResidualPPOPolicy  # noqa: E402


def _params(seed=0):
    g = torch.Generator().manual_seed(seed)
    shapes = [(64, 18), (64,), (64, 64), (64,), (3, 64), (3,), (1, 64), (1,), (3,)]
    return [torch.nn.Parameter(torch.randn(s, generator=g)) for s in shapes]


def _same_tensors(a, b) -> bool:
    return all(x.dtype == y.dtype and x.shape == y.shape and x.detach().numpy().tobytes() == y.detach().numpy().tobytes()
               for x, y in zip(a, b)) and len(a) == len(b)


def _states(opt):
    sd = opt.state_dict()
    return [t for i in sorted(sd["state"]) for t in sd["state"][i].values()], sd["param_groups"]


@pytest.mark.parametrize("options", [{}, {"eps": 1e-5}, {"betas": (0.8, 0.95)}])
def test_exact_adam_is_adam_bit_for_bit(options):
    # 40 steps with changing learning rates (SB3 sets group["lr"] before each update),
    # some gradients missing (that tensor is skipped, as Adam does), and a state_dict
    # round trip halfway (a resumed run continues from Adam's saved state).
    ours, theirs = _params(), _params()
    opt_a, opt_b = ExactAdam(ours, lr=3e-4, **options), torch.optim.Adam(theirs, lr=3e-4, **options)
    g = torch.Generator().manual_seed(1)
    for k in range(40):
        grads = [torch.randn(p.shape, generator=g) * 10.0 ** float(k % 5 - 2) for p in ours]
        for i, (pa, pb, gr) in enumerate(zip(ours, theirs, grads)):
            none = (k % 7 == 3 and i == 2) or (k < 2 and i == 0)  # a tensor whose state starts late
            pa.grad, pb.grad = (None, None) if none else (gr.clone(), gr.clone())
        for opt in (opt_a, opt_b):
            for group in opt.param_groups:
                group["lr"] = 3e-4 * (1.0 - k / 50)
        opt_a.step()
        opt_b.step()
        if k == 20:  # a copy, as from a file (state_dict() returns the live tensors)
            opt_a.load_state_dict(copy.deepcopy(opt_b.state_dict()))
        assert _same_tensors(ours, theirs), k
        sa, sb = _states(opt_a), _states(opt_b)
        assert _same_tensors(sa[0], sb[0]) and sa[1] == sb[1], k


def test_exact_adams_one_buffer_step_is_adam_bit_for_bit():
    # PPO's case: every tensor has a gradient at every step, so all share one step count
    # and the step runs on one buffer per kind. 30 steps with changing learning rates and
    # gradients over eight orders of magnitude, a state_dict round trip (the buffers are
    # rebuilt from the loaded state), a step with one gradient missing (that tensor's
    # count falls behind: the per-tensor path from then on), all against Adam.
    ours, theirs = _params(), _params()
    opt_a, opt_b = ExactAdam(ours, lr=3e-4, eps=1e-5), torch.optim.Adam(theirs, lr=3e-4, eps=1e-5)
    g = torch.Generator().manual_seed(2)
    used = []
    for k in range(30):
        for i, (pa, pb) in enumerate(zip(ours, theirs)):
            gr = torch.randn(pa.shape, generator=g) * 10.0 ** float(k % 9 - 6)
            none = k == 25 and i == 4
            pa.grad, pb.grad = (None, None) if none else (gr.clone(), gr.clone())
        for opt in (opt_a, opt_b):
            opt.param_groups[0]["lr"] = 3e-4 * (1.0 - k / 40)
        opt_a.step()
        opt_b.step()
        used.append(bool(opt_a._flat) and opt_a.state[ours[0]]["exp_avg"]._base is not None)
        if k == 12:
            opt_a.load_state_dict(copy.deepcopy(opt_b.state_dict()))
        assert _same_tensors(ours, theirs), k
        sa, sb = _states(opt_a), _states(opt_b)
        assert _same_tensors(sa[0], sb[0]) and sa[1] == sb[1], k
    assert all(used[1:25]) and used[0] is False  # the first step makes the state (Adam's own)


def test_exact_adam_takes_adams_own_step_for_other_options():
    # AMSGrad, weight decay, maximisation, foreach kernels, a closure: not the copied
    # path, Adam's own (same numbers, and the closure's loss returned).
    for options in ({"amsgrad": True}, {"weight_decay": 0.01}, {"maximize": True}, {"foreach": True}, None):
        ours, theirs = _params(), _params()
        opt_a, opt_b = ExactAdam(ours, lr=1e-3, **(options or {})), torch.optim.Adam(theirs, lr=1e-3, **(options or {}))
        assert ExactAdam._plain(opt_a.param_groups[0]) is (options is None)
        for k in range(5):
            for pa, pb in zip(ours, theirs):
                pa.grad = torch.full_like(pa, 0.5 * (k + 1))
                pb.grad = torch.full_like(pb, 0.5 * (k + 1))
            if options is None:  # the closure case
                assert opt_a.step(lambda: torch.tensor(float(k))) == k
                opt_b.step(lambda: torch.tensor(float(k)))
            else:
                opt_a.step()
                opt_b.step()
        assert _same_tensors(ours, theirs)
        sa, sb = _states(opt_a), _states(opt_b)
        assert _same_tensors(sa[0], sb[0]) and sa[1] == sb[1]
    assert ExactAdam._plain(ExactAdam(_params(), lr=1e-3).param_groups[0])


def test_exact_adam_runs_step_hooks_and_the_profiler_as_adam_does():
    # Its step skips Optimizer's profiling wrapper only while nothing would see it: a
    # registered hook runs once per step (as on Adam), and the numbers stay Adam's.
    ours, theirs = _params(), _params()
    opt_a, opt_b = ExactAdam(ours, lr=1e-3), torch.optim.Adam(theirs, lr=1e-3)
    calls = {"pre": 0, "post": 0, "global": 0}
    opt_a.register_step_pre_hook(lambda *_: calls.__setitem__("pre", calls["pre"] + 1))
    opt_a.register_step_post_hook(lambda *_: calls.__setitem__("post", calls["post"] + 1))
    from torch.optim.optimizer import register_optimizer_step_pre_hook

    handle = register_optimizer_step_pre_hook(
        lambda opt, *_: calls.__setitem__("global", calls["global"] + (opt is opt_a)))
    try:
        for k in range(4):
            for pa, pb in zip(ours, theirs):
                pa.grad = torch.full_like(pa, 0.1 * (k + 1))
                pb.grad = torch.full_like(pb, 0.1 * (k + 1))
            opt_a.step()
            opt_b.step()
            opt_a.zero_grad()
            assert all(p.grad is None for p in ours)
    finally:
        handle.remove()
    assert calls == {"pre": 4, "post": 4, "global": 4}
    assert _same_tensors(ours, theirs)
    with torch.profiler.profile() as prof:  # the step is recorded under Optimizer's name
        for pa in ours:
            pa.grad = torch.ones_like(pa)
        opt_a.step()
        opt_a.zero_grad()
    names = {e.name for e in prof.events()}
    assert "Optimizer.step#ExactAdam.step" in names and "Optimizer.zero_grad#ExactAdam.zero_grad" in names


def _policy(seed=0, **kwargs):
    import gymnasium as gym

    torch.manual_seed(seed)
    obs_space = gym.spaces.Box(-np.inf, np.inf, shape=(18,), dtype=np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    policy = ResidualPPOPolicy(obs_space, act_space, lambda _: 3e-4, net_arch=[64, 64],
                               log_std_init=-2.0, **kwargs)
    with torch.no_grad():  # a non-zero action head, so every gradient is non-trivial
        policy.action_net.weight.normal_(0.0, 0.1)
    return policy


def _evaluated(policy, evaluate, obs, actions):
    policy.optimizer.zero_grad()
    values, log_prob, entropy = evaluate(obs, actions)
    (0.5 * values.square().mean() - log_prob.mean() - 0.01 * entropy.mean()).backward()
    return [values, log_prob, entropy] + [p.grad for p in policy.parameters()]


def test_lean_evaluate_actions_with_separate_feature_extractors_is_sb3s_bit_for_bit():
    # Its other branch (share_features_extractor=False: the actor's and the critic's
    # features apart), which the shipped policy does not take. Both extractors flatten,
    # so their features are equal: what this pins is the actor's and the critic's nets.
    from stable_baselines3.common.policies import ActorCriticPolicy

    policy = _policy(share_features_extractor=False)
    g = torch.Generator().manual_seed(4)
    obs, actions = torch.randn(64, 18, generator=g) * 3.0, torch.randn(64, 3, generator=g)
    sb3 = lambda o, a: ActorCriticPolicy.evaluate_actions(policy, o, a)  # noqa: E731
    ours, theirs = (_evaluated(policy, policy.evaluate_actions, obs, actions),
                    _evaluated(policy, sb3, obs, actions))
    assert _same_tensors(ours, theirs) and all(bool(t.abs().sum() > 0) for t in ours)


def test_lean_evaluate_actions_is_sb3s_bit_for_bit():
    from stable_baselines3.common.policies import ActorCriticPolicy

    policy = _policy()
    g = torch.Generator().manual_seed(3)
    obs, actions = torch.randn(128, 18, generator=g) * 3.0, torch.randn(128, 3, generator=g)
    sb3 = lambda o, a: ActorCriticPolicy.evaluate_actions(policy, o, a)  # noqa: E731
    ours, theirs = (_evaluated(policy, policy.evaluate_actions, obs, actions),
                    _evaluated(policy, sb3, obs, actions))
    assert len(ours) == 3 + 13 and _same_tensors(ours, theirs)  # 13 parameter tensors
    assert all(bool(t.abs().sum() > 0) for t in ours)  # every gradient is non-trivial
    # The networks are called as SB3 calls them: a forward hook runs, once.
    seen = []
    handle = policy.mlp_extractor.policy_net[0].register_forward_hook(lambda *_: seen.append(1))
    assert _same_tensors(_evaluated(policy, policy.evaluate_actions, obs, actions), theirs)
    assert seen == [1]
    handle.remove()
    # What Normal's checks refuse is refused as SB3 refuses it.
    bad = actions.clone()
    bad[5, 1] = float("nan")
    with pytest.raises(ValueError, match="value"):
        policy.evaluate_actions(obs, bad)
    with torch.no_grad():
        policy.log_std.fill_(-torch.inf)  # scale 0: not a positive scale
    with pytest.raises(ValueError, match="scale"):
        policy.evaluate_actions(obs, actions)


@pytest.mark.slow
def test_residual_ppo_trains_to_the_same_weights_as_with_adam():
    # The shipped policy (ExactAdam, the lean evaluate_actions) against SB3's
    # evaluate_actions with torch's Adam: the same seed gives the same weights and
    # optimiser state after three rollouts and their updates.
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import ActorCriticPolicy

    from agents.envs import make_agent_env

    class SB3Evaluation(ResidualPPOPolicy):
        evaluate_actions = ActorCriticPolicy.evaluate_actions

    torch.set_num_threads(1)
    out = []
    for optimizer in (None, torch.optim.Adam):
        env = make_agent_env("residual", scenario="paper", action_repeat=10, scale=10.0,
                             gate_error=1e-3, episode_length_s=0.5)
        kwargs = {"net_arch": [64, 64], "log_std_init": -2.0}
        if optimizer is not None:
            kwargs["optimizer_class"] = optimizer
        model = PPO(SB3Evaluation if optimizer else ResidualPPOPolicy, env, n_steps=64,
                    batch_size=16, n_epochs=3, seed=0,
                    device="cpu", policy_kwargs=kwargs)
        assert type(model.policy.optimizer) is (optimizer or ExactAdam)
        assert model.policy.optimizer.defaults["eps"] == 1e-5  # SB3's for Adam, on both
        model.learn(3 * 64)
        out.append(([p.detach().clone() for p in model.policy.parameters()],
                    _states(model.policy.optimizer)[0]))
        env.close()
    assert _same_tensors(out[0][0], out[1][0]) and _same_tensors(out[0][1], out[1][1])
    assert not np.array_equal(out[0][0][-2].numpy(), np.zeros_like(out[0][0][-2].numpy()))  # it learned
