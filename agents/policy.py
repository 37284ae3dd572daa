"""A trained agent folder as a policy: the same ``predict`` as a controller."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from agents.config import ALGOS, ENV_IDS, RESIDUAL_ONLY, ResidualConfig, algo_class, split_env_kwargs
from agents.envs import make_agent_env
from agents.train import final_mismatch, load_config
from agents.wrappers import wrap_agent_env


def agent_env_config(config: dict) -> tuple[str, str, ResidualConfig, dict[str, Any]]:
    """(mode, scenario, wrapper config, env options) of a ``config.json``.

    Reads the RL-Zoo block (``hyperparams.env_kwargs``) and, for folders written before it
    (such as ``agents/pretrained/residual_sac``), the older ``wrapper``/``env`` blocks,
    whose base controller was always AFxTSMC ("A4").
    """
    mode, hp = config["mode"], config["hyperparams"]
    if "env_kwargs" in hp:
        scenario, wrapper, env_options = split_env_kwargs(hp["env_kwargs"], mode)
    else:
        wrapper = ResidualConfig.from_dict({**hp.get("wrapper", {}), **({"base": "A4"} if mode == "residual" else {})})
        scenario, env_options = None, dict(hp.get("env", {}))
    return mode, config.get("scenario") or scenario or "paper", wrapper, env_options


def _zoo_yaml(path: Path) -> dict:
    """A Zoo ``config.yml``/``args.yml``: YAML whose only non-safe tag is an OrderedDict
    (a list of key/value pairs), read without executing anything."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    def ordered(loader, node):
        return {k: v for k, v in loader.construct_sequence(node.value[0], deep=True)} if node.value else {}

    Loader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", ordered)
    try:
        return yaml.load(path.read_text(), Loader=Loader)
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from None


def zoo_run(folder: Path) -> tuple[dict, Path, Path] | None:
    """(config, model, vecnormalize) of an RL-Zoo run folder (``logs/sac/FaraAT2Residual-v0_1``),
    None if ``folder`` is not one."""
    for env_id in ENV_IDS:
        model = folder / f"{env_id}.zip"
        if model.is_file() and (folder / env_id / "config.yml").is_file():
            block = _zoo_yaml(folder / env_id / "config.yml")
            args = _zoo_yaml(folder / env_id / "args.yml") if (folder / env_id / "args.yml").is_file() else {}
            env_kwargs = args.get("env_kwargs") or block.get("env_kwargs") or {}  # the CLI's win
            config = {"mode": ENV_IDS[env_id], "algo": args.get("algo"), "env_id": env_id,
                      "scenario": env_kwargs.get("scenario"),
                      "hyperparams": {**block, "env_kwargs": env_kwargs}}
            return config, model, folder / env_id / "vecnormalize.pkl"
    return None


class AgentPolicy:
    """Load ``model.zip``, ``vecnormalize.pkl`` and ``config.json`` from ``folder`` (made by
    ``fara-gym train``), or an RL-Zoo run folder (``<env id>.zip``, ``<env id>/config.yml``).

    ``wrap(env)`` puts a ``FaraAT2-v0`` env in the wrappers the agent was trained with
    (same mode, base controller, rate, scale, gate); ``predict`` normalises the wrappers'
    observation with the saved SB3 ``VecNormalize`` and returns the deterministic action.
    """

    def __init__(self, folder: str | Path) -> None:
        folder = Path(folder)
        self.folder = folder
        zoo = zoo_run(folder)
        if zoo is not None:  # trained by python -m rl_zoo3.train
            self.config, model_path, norm_path = zoo
        else:
            self.config = load_config(folder)
            model_path, norm_path = folder / "model.zip", folder / "vecnormalize.pkl"
        if not model_path.is_file():
            raise ValueError(f"{folder} has no model.zip")
        if self.config.get("algo") not in ALGOS:
            raise ValueError(f"{folder}/config.json names no known algo: {self.config.get('algo')!r}")
        self.mode, self.scenario, self.wrapper_config, self.env_options = agent_env_config(self.config)
        try:
            self.model = algo_class(self.config["algo"]).load(str(model_path), device="cpu")
        except Exception as exc:  # a torn or foreign zip
            raise ValueError(f"cannot load {model_path}: {exc}") from None
        hp = self.config["hyperparams"]
        normalized = hp.get("normalize", False) is not False if "env_kwargs" in hp else hp.get("normalize_obs", True)
        self.normalizer = None  # stable_baselines3's VecNormalize, statistics frozen
        if normalized:
            if not norm_path.is_file():
                raise ValueError(f"{folder} was trained with observation normalisation but has no vecnormalize.pkl")
            from stable_baselines3.common.vec_env import VecNormalize

            try:
                with open(norm_path, "rb") as f:
                    normalizer = pickle.load(f)  # VecNormalize drops its venv when pickled
            except Exception as exc:  # truncated or garbage: any unpickling error
                raise ValueError(f"cannot load {norm_path} (torn or not SB3's VecNormalize): "
                                 f"{type(exc).__name__}: {exc}") from None
            if not isinstance(normalizer, VecNormalize):
                raise ValueError(f"cannot load {norm_path}: it holds a "
                                 f"{type(normalizer).__name__}, not SB3's VecNormalize")
            self.normalizer = normalizer
            self.normalizer.training = False
        mismatch = final_mismatch(folder, self.config) if zoo is None else []
        if mismatch:  # each file loads, but not all are of the save config.json describes
            raise ValueError(f"{folder}: {', '.join(mismatch)} differ from the SHA-256 its "
                             f"config.json names (files of two saves, or changed since); "
                             f"fara-gym train --resume --out {folder} repairs an interrupted run")
        self.internals: dict[str, NDArray] = {}

    @property
    def name(self) -> str:
        return self.folder.name

    def wrap(self, env: gym.Env, **changes: Any) -> gym.Env:
        """``env`` in the agent's wrappers; ``changes`` replace fields of its
        ``ResidualConfig`` (e.g. ``residual_space="torque"`` to map the same network's
        residual differently, as ``scripts/rl_coupling.py`` does)."""
        config = ResidualConfig.from_dict({**self.wrapper_config.to_dict(), **changes})
        return wrap_agent_env(env, self.mode, config)

    def make_training_like_env(self) -> gym.Env:
        """An env exactly as the agent was trained on (first scenario, env options)."""
        first = self.scenario.split("+")[0]
        kw = self.wrapper_config.to_dict()
        if self.mode == "pure":
            kw = {k: v for k, v in kw.items() if k not in RESIDUAL_ONLY}
        return make_agent_env(self.mode, scenario=first, **kw, **self.env_options)

    def predict(self, observation: NDArray, state: Any = None, episode_start: NDArray | None = None,
                deterministic: bool = True):
        from fara_gym.validation import check_observations

        obs = check_observations("observation", observation, self.model.observation_space.shape[-1])
        # SB3's normalisation, (obs − mean)/sqrt(var + eps) clipped, in float64, then float32.
        obs = self.normalizer.normalize_obs(obs) if self.normalizer is not None else obs.astype(np.float32)
        action, _ = self.model.predict(obs, deterministic=deterministic)
        return action, None
