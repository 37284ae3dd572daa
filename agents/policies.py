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

from typing import Any

import torch
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.sac.policies import SACPolicy
from stable_baselines3.td3.policies import TD3Policy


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

    @torch.no_grad()
    def step(self, closure=None):
        if closure is not None or not all(self._plain(group) for group in self.param_groups):
            return super().step(closure)
        state = self.state
        if any(p.grad is not None and not state.get(p) for g in self.param_groups for p in g["params"]):
            return super().step()
        for group in self.param_groups:
            beta1, beta2 = group["betas"]
            lr, eps = group["lr"], group["eps"]
            params = [p for p in group["params"] if p.grad is not None]
            if not params:
                continue
            grads = [p.grad for p in params]
            states = [state[p] for p in params]
            steps = [st["step"] for st in states]
            exp_avgs = [st["exp_avg"] for st in states]
            exp_avg_sqs = [st["exp_avg_sq"] for st in states]
            # Adam's per-tensor operations, each as one call over all tensors (on the CPU
            # a loop over the same kernels, the same numbers).
            torch._foreach_add_(steps, 1)
            torch._foreach_lerp_(exp_avgs, grads, 1 - beta1)
            torch._foreach_mul_(exp_avg_sqs, beta2)
            torch._foreach_addcmul_(exp_avg_sqs, grads, grads, 1 - beta2)
            counts = torch.stack(steps).tolist()  # each step_t.item()
            bias_correction2_sqrt = [(1 - beta2**step) ** 0.5 for step in counts]
            neg_step_size = [-(lr / (1 - beta1**step)) for step in counts]
            denom = torch._foreach_sqrt(exp_avg_sqs)
            torch._foreach_div_(denom, bias_correction2_sqrt)
            torch._foreach_add_(denom, eps)
            torch._foreach_addcdiv_(params, exp_avgs, denom, neg_step_size)
        return None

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
    numbers, bit for bit) unless ``optimizer_class`` is given."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        if "optimizer_class" not in kwargs:
            kwargs["optimizer_class"] = ExactAdam
            if kwargs.get("optimizer_kwargs") is None:
                kwargs["optimizer_kwargs"] = {"eps": 1e-5}  # what SB3 gives its default Adam
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        zero_actor_mean(self)


RESIDUAL_POLICIES = {"sac": ResidualSACPolicy, "td3": ResidualTD3Policy, "ppo": ResidualPPOPolicy}
