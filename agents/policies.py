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


class ResidualPPOPolicy(ActorCriticPolicy):
    """PPO's ``MlpPolicy`` with a zero action head, on SB3's ``evaluate_actions`` and SB3's
    optimiser, ``torch.optim.Adam`` (eps=1e-5), by default with torch's multi-tensor step
    (``foreach=True``: the same numbers as its per-tensor step, bit for bit, in fewer calls
    over PPO's small tensors; tested)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        if kwargs.get("optimizer_class") in (None, torch.optim.Adam) and kwargs.get("optimizer_kwargs") is None:
            kwargs["optimizer_kwargs"] = {"eps": 1e-5, "foreach": True}  # SB3's eps for its Adam
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        zero_actor_mean(self)


RESIDUAL_POLICIES = {"sac": ResidualSACPolicy, "td3": ResidualTD3Policy, "ppo": ResidualPPOPolicy}
