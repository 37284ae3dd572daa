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
    tensor the same eight tensor operations and a read of its step count, after some tens
    of µs of per-step bookkeeping (building the tensor lists, reading each option). This
    step does the same arithmetic in the same order on the same state (``state_dict`` is
    Adam's), the step counts incremented and read in one call each for all tensors;
    every other configuration, the first step of each tensor (its state is made) and a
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
            states = [state[p] for p in params]
            steps = [st["step"] for st in states]
            # Each tensor's step_t += 1 and step_t.item(), in two calls for all.
            torch._foreach_add_(steps, 1)
            for param, st, step in zip(params, states, torch.stack(steps).tolist()):
                grad, exp_avg, exp_avg_sq = param.grad, st["exp_avg"], st["exp_avg_sq"]
                exp_avg.lerp_(grad, 1 - beta1)
                exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
                bias_correction1 = 1 - beta1**step
                bias_correction2 = 1 - beta2**step
                step_size = lr / bias_correction1
                bias_correction2_sqrt = bias_correction2**0.5
                denom = (exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(eps)
                param.addcdiv_(exp_avg, denom, value=-step_size)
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
