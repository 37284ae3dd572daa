"""A Gymnasium ``VectorEnv`` with SAME_STEP autoreset as a Stable-Baselines3 ``VecEnv``.

SB3 expects what its ``DummyVecEnv`` returns: on ``done`` the next episode's first
observation, with the last one in ``infos[i]["terminal_observation"]`` and
``infos[i]["TimeLimit.truncated"]`` telling a time limit from a termination. Gymnasium's
SAME_STEP autoreset returns exactly that, in ``info["final_obs"]``; this adapter only
re-labels it, so SB3 sees N arms of one PyBullet world as N environments.
"""

from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv


class SB3VecEnv(VecEnv):
    """Stable-Baselines3 view of ``venv`` (``agents.vector_residual.ResidualVectorEnv`` or
    a ``FaraAT2VectorEnv`` with ``autoreset_mode="SameStep"``)."""

    def __init__(self, venv: Any) -> None:
        mode = venv.metadata.get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(f"SB3VecEnv needs a vector env with SAME_STEP autoreset, got {mode}")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None
        # Episode statistics as SB3's Monitor writes them (info["episode"] at each end),
        # so the training env is wrapped like the evaluation env (VecNormalize over a VecEnv).
        self._t0 = time.time()
        self._returns = np.zeros(self.num_envs)
        self._lengths = np.zeros(self.num_envs, dtype=np.int64)

    def reset(self) -> np.ndarray:
        seeds = [s for s in self._seeds] if any(s is not None for s in self._seeds) else None
        obs, _ = self.venv.reset(seed=seeds)
        self._returns[:] = 0.0
        self._lengths[:] = 0
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        done = terminated | truncated
        self._returns += reward
        self._lengths += 1
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(done):
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos[i]["episode"] = {"r": round(float(self._returns[i]), 6),
                                   "l": int(self._lengths[i]),
                                   "t": round(time.time() - self._t0, 6)}
            self._returns[i], self._lengths[i] = 0.0, 0
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        values = list(self.venv.get_attr(attr_name))
        return [values[i] for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        raise AttributeError("the arms' options are fixed when the vector env is built")

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None,
                   **method_kwargs: Any) -> list[Any]:
        """``venv.<method_name>(i, *args, **kwargs)`` for each arm i of ``indices``: the
        per-arm methods of the vector env (e.g. ``restore_reset_rng``)."""
        method = getattr(self.venv, method_name, None)
        if method is None:
            raise AttributeError(f"the vector env has no per-arm method {method_name!r}")
        return [method(i, *method_args, **method_kwargs) for i in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(self._get_indices(indices))

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs


def make_vec_env(scenarios: Sequence[str], mode: str, config: Any, env_options: dict | None,
                 seed: int, n_envs: int) -> VecEnv:
    """The training ``VecEnv`` of ``n_envs`` arms in one PyBullet world: arm i runs
    scenario ``scenarios[i % len(scenarios)]`` with ``env_options`` on top (as
    ``agents.envs.make_agent_env`` builds each env of the per-env path, 30 s episodes unless
    ``episode_length_s`` says otherwise), composed by ``ResidualVectorEnv`` with
    ``config`` (an ``agents.config.ResidualConfig``); seeded with seed + i at the first reset.
    ``["suite:train"]``: every arm draws a new episode of the training distribution at each
    reset (``agents.suites.draw_training_episode``), arm i the episodes of the per-env
    path's ``SampledEpisodeEnv`` i."""
    from agents.envs import DEFAULT_EPISODE_S
    from agents.scenarios import scenario_kwargs
    from agents.suites import draw_training_episode, is_suite_scenario
    from agents.vector_residual import ResidualVectorEnv
    from fara_gym.vector_env import FaraAT2VectorEnv

    sampled = any(is_suite_scenario(s) for s in scenarios)
    if sampled and list(scenarios) != ["suite:train"]:
        raise ValueError(f"only the training distribution can be trained on, got scenarios "
                         f"{list(scenarios)!r}")
    arms = []
    for i in range(n_envs):
        # An episode's options go on top of these, as SampledEpisodeEnv's on the "paper" env's.
        name = "paper" if sampled else scenarios[i % len(scenarios)]
        options = {**scenario_kwargs(name), **(env_options or {})}
        options.setdefault("episode_length_s", DEFAULT_EPISODE_S)
        arms.append(options)
    inner = FaraAT2VectorEnv(num_envs=n_envs, autoreset_mode="Disabled", arm_options=arms,
                             episode_options=draw_training_episode if sampled else None)
    venv = SB3VecEnv(ResidualVectorEnv(inner, mode=mode, config=config))
    venv.seed(seed)
    return venv
