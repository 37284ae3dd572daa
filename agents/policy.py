"""A trained agent folder as a policy: the same ``predict`` as a controller."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.train import load_config, make_env
from agents.wrappers import ControllerActionWrapper


class AgentPolicy:
    """Load ``model.zip``, ``vecnormalize.pkl`` and ``config.json`` from ``folder``.

    ``wrap(env)`` puts a ``FaraAT2-v0`` env in the wrapper the agent was trained with
    (same mode, rate, scale, gate); ``predict`` normalises the wrapper's observation with
    the saved statistics and returns the deterministic action.
    """

    def __init__(self, folder: str | Path) -> None:
        from stable_baselines3 import PPO, SAC, TD3

        folder = Path(folder)
        self.folder = folder
        self.config = load_config(folder)
        model_path = folder / "model.zip"
        if not model_path.is_file():
            raise ValueError(f"{folder} has no model.zip")
        cls = {"sac": SAC, "td3": TD3, "ppo": PPO}.get(self.config.get("algo"))
        if cls is None:
            raise ValueError(f"{folder}/config.json names no known algo: {self.config.get('algo')!r}")
        try:
            self.model = cls.load(str(model_path), device="cpu")
        except Exception as exc:  # a torn or foreign zip
            raise ValueError(f"cannot load {model_path}: {exc}") from None
        self._norm = None
        norm_path = folder / "vecnormalize.pkl"
        if self.config["hyperparams"].get("normalize_obs", True):
            if not norm_path.is_file():
                raise ValueError(f"{folder} was trained with normalize_obs but has no vecnormalize.pkl")
            try:
                with open(norm_path, "rb") as f:
                    vn = pickle.load(f)
                self._norm = (np.asarray(vn.obs_rms.mean, dtype=np.float64),
                              np.sqrt(np.asarray(vn.obs_rms.var, dtype=np.float64) + vn.epsilon),
                              float(vn.clip_obs))
            except Exception as exc:  # truncated, foreign or garbage: any unpickling error
                raise ValueError(f"cannot load {norm_path} (torn or not SB3's VecNormalize): "
                                 f"{type(exc).__name__}: {exc}") from None
        self.internals: dict[str, NDArray] = {}

    @property
    def name(self) -> str:
        return self.folder.name

    def wrap(self, env: Any) -> ControllerActionWrapper:
        from controllers import AFxTSMC

        return ControllerActionWrapper(env, mode=self.config["mode"], base_factory=AFxTSMC.from_env,
                                       **self.config["hyperparams"].get("wrapper", {}))

    def make_training_like_env(self):
        """An env exactly as the agent was trained on (scenario and env options)."""
        hp = self.config["hyperparams"]
        first = self.config["scenario"].split("+")[0]
        return make_env(first, self.config["mode"], hp.get("wrapper", {}), hp.get("env", {}))

    def predict(self, observation: NDArray, state: Any = None, episode_start: NDArray | None = None,
                deterministic: bool = True):
        obs = np.asarray(observation, dtype=np.float64)
        if self._norm is not None:
            mean, std, clip = self._norm
            obs = np.clip((obs - mean) / std, -clip, clip)
        action, _ = self.model.predict(obs.astype(np.float32), deterministic=deterministic)
        return action, None
