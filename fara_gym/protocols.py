"""The contracts between the layers, as Protocols: what a policy must provide.

``PolicyPredictor`` has the signature of Stable-Baselines3's
``stable_baselines3.common.type_aliases.PolicyPredictor`` without importing SB3, so an SB3
model, a controller (``controllers.ControllerPolicy``) and a loaded agent all satisfy it
structurally; ``fara_gym.experiments.rollout`` and ``agents.evaluate`` are typed against it.
``PolicyWithInternals`` adds the ``internals`` a rollout records (the sliding variable,
gains, disturbance estimate, … after each call; arrays (n_envs, 3)).
"""

from __future__ import annotations

from typing import Mapping, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class PolicyPredictor(Protocol):
    """Anything with SB3's ``predict``: actions (n_envs, 3) or (3,) for observations
    (n_envs, 19) or (19,), and the recurrent state (None for feed-forward policies)."""

    def predict(self, observation: np.ndarray | dict[str, np.ndarray],
                state: tuple[np.ndarray, ...] | None = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = False) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        ...


@runtime_checkable
class PolicyWithInternals(PolicyPredictor, Protocol):
    """A ``PolicyPredictor`` that exposes what it computed in its last call:
    ``internals[name]`` (n_envs, 3) per quantity (controllers: ``"s"``, ``"gain"``,
    ``"d_hat"``, ``"u_eq"``, ``"u_r"``, ``"torque"`` as they apply)."""

    internals: Mapping[str, np.ndarray]
