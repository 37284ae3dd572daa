"""Policies whose deterministic action starts at exactly zero: an untrained residual agent
is its base controller, bit for bit.

Name them in a hyperparameter file (``policy: agents.policies.ResidualSACPolicy``): both
``fara-gym train`` and ``python -m rl_zoo3.train`` resolve a dotted ``policy`` to the class.
Each is the algorithm's ``MlpPolicy`` with the last layer of the actor's mean zeroed after
it is built (no random numbers are drawn for it, so every other weight is the one
``MlpPolicy`` would have): SAC's mean head (tanh(0) = 0), TD3's last linear layer before the
tanh (and its target copy), PPO's action head (the Gaussian mean; the clip of 0 is 0).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.sac.policies import SACPolicy
from stable_baselines3.td3.policies import TD3Policy
from torch.optim.optimizer import _global_optimizer_post_hooks, _global_optimizer_pre_hooks


def _zero(layers) -> None:
    with torch.no_grad():
        for layer in layers:
            layer.weight.zero_()
            layer.bias.zero_()


def _last_linear(net: torch.nn.Module) -> torch.nn.Linear:
    return [m for m in net.mu if isinstance(m, torch.nn.Linear)][-1]


def zero_actor_mean(policy: Any) -> None:
    """Zero the last layer of the actor's mean of an SAC, TD3 or PPO policy (in place)."""
    if isinstance(policy, SACPolicy):
        _zero([policy.actor.mu])
    elif isinstance(policy, TD3Policy):
        _zero([_last_linear(policy.actor), _last_linear(policy.actor_target)])
    elif isinstance(policy, ActorCriticPolicy):
        _zero([policy.action_net])
    else:
        raise ValueError(f"no zero-initialisation for a {type(policy).__name__}")


class ResidualSACPolicy(SACPolicy):
    """SAC's ``MlpPolicy`` with a zero mean head."""

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        zero_actor_mean(self)


class ResidualTD3Policy(TD3Policy):
    """TD3's ``MlpPolicy`` with a zero last actor layer (actor and target)."""

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        zero_actor_mean(self)


def _observed(opt: torch.optim.Optimizer) -> bool:
    """Whether a profiler or an optimizer step hook would see ``opt``'s step."""
    return bool(torch._C._autograd._profiler_enabled() or _global_optimizer_pre_hooks
                or _global_optimizer_post_hooks or opt._optimizer_step_pre_hooks
                or opt._optimizer_step_post_hooks)


def _adam_step(opt: torch.optim.Optimizer, closure=None):
    """``torch.optim.Adam.step`` without the profiler/hook wrapper Optimizer puts on it once
    a plain Adam has been built (``ExactAdam.step`` has already taken it or not)."""
    step = torch.optim.Adam.step
    return (step.__wrapped__ if getattr(step, "hooked", False) else step)(opt, closure)


class ExactAdam(torch.optim.Adam):
    """``torch.optim.Adam`` with the same numbers, bit for bit, and less time per step.

    PPO's update runs Adam once per minibatch over 13 small tensors, and on the CPU torch
    takes its single-tensor path (``torch.optim.adam._single_tensor_adam``): for each
    tensor the same eight tensor operations and a read of its step count (some 120 calls
    of a few µs each), after some tens of µs of per-step bookkeeping (building the tensor
    lists, reading each option). This step does the same arithmetic on the same state
    (``state_dict`` is Adam's), each operation as one ``torch._foreach_*`` call over all
    tensors, which on the CPU loops over the same kernels: the same numbers, in about
    ten calls. Every other configuration, the first step of each tensor (its state is made) and a
    closure go to Adam's own ``step``. Pinned against
    ``torch.optim.Adam`` (``tests/agents/test_policies.py``), so a torch whose Adam changes
    its arithmetic fails there, not silently.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._flat: dict[tuple, tuple] = {}  # _flat_state's buffers

    def step(self, closure=None):
        """Adam's step. Optimizer wraps every optimiser class's ``step`` in a profiler
        record and its step hooks (``Optimizer.profile_hook_step``), which cost ~16 µs of
        a ~190 µs step (measured); the wrapper is taken only when a profiler or a hook is
        there to see it, or with a closure."""
        if closure is None and not _observed(self):
            out = self._exact_step()
            self._optimizer_step_code()  # as the wrapper (a no-op a profiler can trace)
            return out
        return self._observed_step(closure)

    step.hooked = True  # Optimizer._patch_step_function: this step is not to be wrapped

    def zero_grad(self, set_to_none: bool = True) -> None:
        """Optimizer's ``zero_grad`` (every gradient to None) without its profiler record
        when no profiler runs (measured ~17 → ~4 µs per call); otherwise Optimizer's own."""
        if (not set_to_none or self.defaults.get("foreach") or self.defaults.get("fused")
                or torch._C._autograd._profiler_enabled()):
            return super().zero_grad(set_to_none)
        for group in self.param_groups:
            for p in group["params"]:
                if p.grad is not None:
                    p.grad = None

    @torch.no_grad()
    def _exact_step(self, closure=None):
        if closure is not None or not all(self._plain(group) for group in self.param_groups):
            return _adam_step(self, closure)
        state = self.state
        if any(p.grad is not None and not state.get(p) for g in self.param_groups for p in g["params"]):
            return _adam_step(self)
        for group in self.param_groups:
            beta1, beta2 = group["betas"]
            lr, eps = group["lr"], group["eps"]
            params = [p for p in group["params"] if p.grad is not None]
            if not params:
                continue
            grads = [p.grad for p in params]
            states = [state[p] for p in params]
            flat = self._flat_state(params, grads, states)
            if flat is not None:
                # Every tensor at the same step (PPO's case): Adam's operations once each
                # on one buffer of each kind (the moments and step counts: each tensor's
                # state a view of theirs; the gradients and parameters: gathered into
                # theirs, the parameters copied back). Elementwise with the same scalars:
                # the same numbers as per tensor (tested byte for byte against Adam; torch's
                # vectorised and scalar loops agree on these operations).
                step_buf, m, v, g, w, g_views, w_views = flat
                step_buf.add_(1)
                count = step_buf[0].item()
                torch._foreach_copy_(g_views, grads)
                torch._foreach_copy_(w_views, params)
                m.lerp_(g, 1 - beta1)
                v.mul_(beta2)
                v.addcmul_(g, g, value=1 - beta2)
                denom = v.sqrt()
                denom.div_((1 - beta2**count) ** 0.5)
                denom.add_(eps)
                w.addcdiv_(m, denom, value=-(lr / (1 - beta1**count)))
                torch._foreach_copy_(params, w_views)
                continue
            # The per-tensor path (the one-buffer step above needs none of these lists).
            steps = [st["step"] for st in states]
            exp_avgs = [st["exp_avg"] for st in states]
            exp_avg_sqs = [st["exp_avg_sq"] for st in states]
            torch._foreach_add_(steps, 1)
            counts = torch.stack(steps).tolist()  # each step_t.item()
            # Adam's per-tensor operations, each as one call over all tensors (on the CPU
            # a loop over the same kernels, the same numbers).
            torch._foreach_lerp_(exp_avgs, grads, 1 - beta1)
            torch._foreach_mul_(exp_avg_sqs, beta2)
            torch._foreach_addcmul_(exp_avg_sqs, grads, grads, 1 - beta2)
            bias_correction2_sqrt = [(1 - beta2**step) ** 0.5 for step in counts]
            neg_step_size = [-(lr / (1 - beta1**step)) for step in counts]
            denom = torch._foreach_sqrt(exp_avg_sqs)
            torch._foreach_div_(denom, bias_correction2_sqrt)
            torch._foreach_add_(denom, eps)
            torch._foreach_addcdiv_(params, exp_avgs, denom, neg_step_size)
        return None

    _observed_step = torch.optim.Optimizer.profile_hook_step(_exact_step)

    def _flat_state(self, params: list, grads: list, states: list):
        """Buffers for ``params``' one-buffer step: (step counts (n,), exp_avg,
        exp_avg_sq, gradients, parameters, views of the gradient and parameter buffers
        shaped as each tensor), the first three holding the state (each tensor's state
        views of them; made as exact copies of the states whenever the states are not
        those views, e.g. after ``load_state_dict``). None when one buffer cannot serve:
        step counts that differ, mixed dtypes, non-contiguous tensors."""
        key = tuple(map(id, params))
        flat = self._flat.get(key)
        if flat is not None and all(st["step"] is s and st["exp_avg"] is a and st["exp_avg_sq"] is b
                                    for st, s, a, b in zip(states, *flat[1])):
            return flat[0]
        dtype = params[0].dtype
        if not all(t.dtype == dtype and t.is_contiguous() and t.layout == torch.strided
                   for group in (params, grads) for t in group):
            return None
        if not all(st[k].dtype == dtype and st[k].is_contiguous() for st in states
                   for k in ("exp_avg", "exp_avg_sq")):
            return None
        steps = [st["step"] for st in states]
        if len({t.dtype for t in steps}) != 1 or len(set(torch.stack(steps).tolist())) != 1:
            return None
        sizes = [p.numel() for p in params]
        step_buf = torch.stack(steps)
        views = [list(step_buf.unbind())]  # 0-dim views, as Adam's step tensors
        bufs = [step_buf]
        for k in ("exp_avg", "exp_avg_sq"):
            buf = torch.cat([st[k].view(-1) for st in states])
            views.append([x.view_as(p) for x, p in zip(buf.split(sizes), params)])
            bufs.append(buf)
        for k, vs in zip(("step", "exp_avg", "exp_avg_sq"), views):
            for st, x in zip(states, vs):
                st[k] = x
        g, w = torch.empty(sum(sizes), dtype=dtype), torch.empty(sum(sizes), dtype=dtype)
        out = (*bufs, g, w, *([x.view_as(p) for x, p in zip(b.split(sizes), params)] for b in (g, w)))
        self._flat = {key: (out, views)}  # the latest parameter set only
        return out

    @staticmethod
    def _plain(group: dict) -> bool:
        """The options under which Adam takes the path copied above: real CPU tensors,
        float hyperparameters, no weight decay, AMSGrad, maximisation, foreach or fused
        kernels, capturable or differentiable steps."""
        beta1, beta2 = group["betas"]
        return (not group["amsgrad"] and not group["maximize"] and group["weight_decay"] == 0
                and not group["foreach"] and not group["fused"] and not group["capturable"]
                and not group["differentiable"]
                and all(type(x) is float for x in (group["lr"], beta1, beta2, group["eps"]))
                and all(p.device.type == "cpu" and not p.is_complex() for p in group["params"]))


class ResidualPPOPolicy(ActorCriticPolicy):
    """PPO's ``MlpPolicy`` with a zero action head; its optimiser ``ExactAdam`` (Adam's
    numbers, bit for bit) unless ``optimizer_class`` is given, and a leaner
    ``evaluate_actions`` (the same numbers, bit for bit)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        if "optimizer_class" not in kwargs:
            kwargs["optimizer_class"] = ExactAdam
            if kwargs.get("optimizer_kwargs") is None:
                kwargs["optimizer_kwargs"] = {"eps": 1e-5}  # what SB3 gives its default Adam
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        zero_actor_mean(self)

    def evaluate_actions(self, obs: torch.Tensor, actions: torch.Tensor):
        """``ActorCriticPolicy.evaluate_actions`` (values (B, 1), log-likelihoods (B,) and
        entropies (B,) of ``actions`` (B, action_dim)) with the same tensor operations in
        the same order, so the same numbers and gradients bit for bit (tested), in less
        time: the diagonal Gaussian's log-likelihood and entropy written out as
        ``torch.distributions.Normal`` computes them, without building the distribution
        (its construction and argument checks were ~40 of ~240 µs per minibatch,
        measured). Used by PPO's update only (the rollouts sample through SB3's own
        distribution). The networks are SB3's, called as SB3 calls them (hooks run)."""
        if type(self.action_dist) is not DiagGaussianDistribution:
            return super().evaluate_actions(obs, actions)
        features = self.extract_features(obs)
        if self.share_features_extractor:
            latent_pi, latent_vf = self.mlp_extractor(features)
        else:
            pi_features, vf_features = features
            latent_pi = self.mlp_extractor.forward_actor(pi_features)
            latent_vf = self.mlp_extractor.forward_critic(vf_features)
        mean_actions = self.action_net(latent_pi)
        # DiagGaussianDistribution.proba_distribution and Normal(mean, std)'s broadcast_all.
        action_std = torch.ones_like(mean_actions) * self.log_std.exp()
        loc, scale = torch.broadcast_tensors(mean_actions, action_std)
        # What Normal's argument checks would refuse (a NaN mean, a scale not > 0, a NaN
        # action) goes to SB3's path: it raises there as before (or, with torch's checks
        # switched off, gives these same numbers).
        if not (actions.shape == loc.shape and bool(
                (loc == loc).logical_and_(scale > 0).logical_and_(actions == actions).all())):
            return super().evaluate_actions(obs, actions)
        # Normal.log_prob, then sum_independent_dims.
        var = scale**2
        log_prob = (-((actions - loc) ** 2) / (2 * var) - scale.log()
                    - math.log(math.sqrt(2 * math.pi))).sum(dim=1)
        values = self.value_net(latent_vf)
        entropy = (0.5 + 0.5 * math.log(2 * math.pi) + torch.log(scale)).sum(dim=1)
        return values, log_prob, entropy


RESIDUAL_POLICIES = {"sac": ResidualSACPolicy, "td3": ResidualTD3Policy, "ppo": ResidualPPOPolicy}
