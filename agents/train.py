"""``fara-gym train``: Stable-Baselines3 agents, pure or residual on top of AFxTSMC.

Hyperparameters come from ``agents/hyperparams/<algo>.yml`` (one block per mode, RL-Zoo
style) or a file given with ``--hyperparams``, and ``--set key=value`` overrides any key
(dotted for nested ones: ``--set wrapper.action_repeat=20``). The output folder holds
``model.zip``, ``vecnormalize.pkl`` (observation statistics), ``config.json`` (the fully
resolved configuration, which ``fara-gym evaluate`` reads back), ``checkpoints/`` (with
replay buffer and normalisation, for ``--resume``), ``eval/`` (periodic evaluation) and
``tb/`` (TensorBoard logs).
"""

from __future__ import annotations

import copy
import inspect
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents.scenarios import scenario_kwargs, scenario_names
from agents.wrappers import ControllerActionWrapper
from fara_gym.experiments.io import write_json

ALGOS = ("sac", "td3", "ppo")
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
WRAPPER_KEYS = {"action_repeat", "scale", "gate_error", "action_penalty", "log_error_weight",
                "hide_residual", "residual_space"}


def load_hyperparams(algo: str, mode: str, path: str | Path | None = None,
                     overrides: list[str] | None = None) -> dict[str, Any]:
    """The resolved hyperparameters of ``algo`` in ``mode``; ``ValueError`` on a bad file or key."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    path = Path(path) if path else HYPERPARAMS_DIR / f"{algo}.yml"
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ValueError(f"cannot read hyperparameter file {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"hyperparameter file {path} is not valid YAML: {exc}") from None
    if not isinstance(data, dict) or mode not in data or not isinstance(data[mode], dict):
        raise ValueError(f"hyperparameter file {path} has no mapping for mode {mode!r}")
    hp = copy.deepcopy(data[mode])
    for item in overrides or []:
        if "=" not in item:
            raise ValueError(f"--set takes key=value, got {item!r}")
        key, text = item.split("=", 1)
        value = yaml.safe_load(text)
        node = hp
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"--set {key}: {p} is not a mapping")
        node[leaf] = value
    unknown = set(hp.get("wrapper", {})) - WRAPPER_KEYS
    if unknown:
        raise ValueError(f"unknown wrapper option(s) {sorted(unknown)}; valid: {sorted(WRAPPER_KEYS)}")
    n_envs = hp.get("n_envs", 1)
    if not (isinstance(n_envs, int) and n_envs >= 1):
        raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
    return hp


def make_env(scenario: str, mode: str, wrapper: dict, env_options: dict | None = None):
    """One wrapped env of ``scenario`` (a thunk-friendly factory for vector envs)."""
    from controllers import AFxTSMC
    from fara_gym.env import FaraAT2Env

    options = {**scenario_kwargs(scenario), **(env_options or {})}
    valid = set(inspect.signature(FaraAT2Env.__init__).parameters) - {"self"}
    unknown = sorted(set(options) - valid)
    if unknown:
        raise ValueError(f"unknown env option(s) {unknown}; valid: {sorted(valid)}")
    env = FaraAT2Env(**options)
    return ControllerActionWrapper(env, mode=mode, base_factory=AFxTSMC.from_env, **wrapper)


def _vec_env(scenario, mode, hp, seed, n_envs):
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    names = scenario_names(scenario)
    if n_envs > 1 and hp.get("batched", True):
        # N arms in one PyBullet world, the base controller batched over them.
        from agents.sb3_vec import make_vec_env

        return make_vec_env(names, mode, hp.get("wrapper", {}), hp.get("env", {}), seed, n_envs)

    def thunk(i):
        return lambda: Monitor(make_env(names[i % len(names)], mode, hp.get("wrapper", {}), hp.get("env", {})))

    # Off-policy updates dominate the cost; subprocesses only pay for themselves from 4 envs.
    cls = SubprocVecEnv if n_envs >= 4 else DummyVecEnv
    venv = cls([thunk(i) for i in range(n_envs)])
    venv.seed(seed)
    return venv


def zero_last_layer(model: Any, algo: str) -> None:
    """Make the deterministic action exactly 0: the untrained residual agent is the base
    controller. SAC: the mean head; TD3: the last linear layer before tanh (and its
    target copy); PPO: the action head (the Gaussian mean)."""
    import torch

    if algo == "sac":
        layers = [model.actor.mu]
    elif algo == "td3":
        layers = [[m for m in net.mu if isinstance(m, torch.nn.Linear)][-1]
                  for net in (model.actor, model.actor_target)]
    else:
        layers = [model.policy.action_net]
    with torch.no_grad():
        for layer in layers:
            layer.weight.zero_()
            layer.bias.zero_()


def _latest_checkpoint(folder: Path) -> tuple[Path, int] | None:
    found = []
    for p in folder.glob("rl_model_*_steps.zip"):
        try:
            found.append((int(p.stem.split("_")[2]), p))
        except (IndexError, ValueError):
            continue
    if not found:
        return None
    steps, path = max(found)
    return path, steps


def train(mode: str, algo: str, timesteps: int, seed: int, out: str | Path,
          scenario: str = "payload", hyperparams: str | Path | None = None,
          overrides: list[str] | None = None, eval_freq: int = 5000, eval_episodes: int = 1,
          checkpoint_freq: int = 5000, resume: bool = False, progress_bar: bool = True,
          n_envs: int | None = None) -> Path:
    """Train one agent; return the output folder. Every input is validated before any work
    (and before torch is imported, so a typo fails in a fraction of a second)."""
    if mode not in ("residual", "pure"):
        raise ValueError(f"mode must be 'residual' or 'pure', got {mode!r}")
    if not (isinstance(timesteps, int) and timesteps > 0):
        raise ValueError(f"timesteps must be a positive integer, got {timesteps!r}")
    names = scenario_names(scenario)
    hp = load_hyperparams(algo, mode, hyperparams,
                          [*(overrides or []), *([f"n_envs={n_envs}"] if n_envs is not None else [])])
    out = Path(out)
    ckpt_dir = out / "checkpoints"
    latest = _latest_checkpoint(ckpt_dir) if resume else None
    if resume and latest is None:
        raise ValueError(f"--resume: no checkpoint in {ckpt_dir}")
    if not resume and (out / "model.zip").exists():
        raise ValueError(f"{out} already holds a trained model; choose another --out or pass --resume")
    # Build one env now: the env and wrapper options are validated before any training.
    for name in names:
        make_env(name, mode, hp.get("wrapper", {}), hp.get("env", {})).close()

    import torch
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)  # small nets: threads cost more than they give; 2 runs share 2 cores
    config = {"mode": mode, "algo": algo, "timesteps": timesteps, "seed": seed,
              "scenario": scenario, "hyperparams": hp}
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "config.json", config)

    hp = copy.deepcopy(hp)
    n_envs = hp.pop("n_envs", 1)
    normalize = hp.pop("normalize_obs", True)
    hp.pop("wrapper", None), hp.pop("env", None), hp.pop("batched", None)
    noise_std = hp.pop("action_noise_std", None)
    venv = _vec_env(scenario, mode, config["hyperparams"], seed, n_envs)
    eval_env = _vec_env(names[-1], mode, config["hyperparams"], seed + 1000, 1)
    if normalize:
        if latest is not None:
            venv = VecNormalize.load(str(ckpt_dir / f"rl_model_vecnormalize_{latest[1]}_steps.pkl"), venv)
        else:
            venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0)
        eval_env = VecNormalize(eval_env, norm_obs=True, norm_reward=False, clip_obs=10.0, training=False)
    cls = {"sac": SAC, "td3": TD3, "ppo": PPO}[algo]
    if algo == "td3" and noise_std:
        hp["action_noise"] = NormalActionNoise(np.zeros(3), noise_std * np.ones(3))
    if latest is not None:
        model = cls.load(str(latest[0]), env=venv, tensorboard_log=str(out / "tb"))
        buffer = ckpt_dir / f"rl_model_replay_buffer_{latest[1]}_steps.pkl"
        if algo != "ppo" and buffer.is_file():
            model.load_replay_buffer(str(buffer))
    else:
        model = cls("MlpPolicy", venv, seed=seed, verbose=0, tensorboard_log=str(out / "tb"), **hp)
        if mode == "residual":
            zero_last_layer(model, algo)
    callbacks = CallbackList([
        _pruning_checkpoints(CheckpointCallback)(
            max(checkpoint_freq // n_envs, 1), str(ckpt_dir),
            save_replay_buffer=algo != "ppo", save_vecnormalize=normalize),
        EvalCallback(eval_env, n_eval_episodes=eval_episodes, eval_freq=max(eval_freq // n_envs, 1),
                     log_path=str(out / "eval"), deterministic=True, verbose=0),
    ])
    remaining = timesteps - (latest[1] if latest else 0)
    if remaining > 0:
        model.learn(remaining, callback=callbacks, progress_bar=progress_bar,
                    reset_num_timesteps=latest is None, tb_log_name=f"{algo}_{mode}")
    _save_atomically(model, venv if normalize else None, out)
    venv.close()
    eval_env.close()
    return out


def _pruning_checkpoints(base: type) -> type:
    """SB3's CheckpointCallback that keeps only the newest two checkpoints: a replay
    buffer is ~18 MB, and --resume needs only the latest."""

    class PruningCheckpointCallback(base):
        def _on_step(self) -> bool:
            result = super()._on_step()
            if self.n_calls % self.save_freq == 0:
                steps = sorted({int(p.stem.split("_")[-2]) for p in Path(self.save_path).glob("rl_model_*_steps.*")
                                if p.stem.split("_")[-2].isdigit()})
                for old in steps[:-2]:
                    for name in (f"rl_model_{old}_steps.zip", f"rl_model_replay_buffer_{old}_steps.pkl",
                                 f"rl_model_vecnormalize_{old}_steps.pkl"):
                        (Path(self.save_path) / name).unlink(missing_ok=True)
            return result

    return PruningCheckpointCallback


def _save_atomically(model: Any, venv: Any, out: Path) -> None:
    # SB3 writes in place; save beside the target and rename, so a kill leaves the old
    # model or the new one, never a torn file.
    tmp = out / ".tmp_model.zip"
    model.save(str(tmp))
    os.replace(tmp, out / "model.zip")
    if venv is not None:
        tmpv = out / ".tmp_vecnormalize.pkl"
        venv.save(str(tmpv))
        os.replace(tmpv, out / "vecnormalize.pkl")


def load_config(folder: str | Path) -> dict:
    path = Path(folder) / "config.json"
    try:
        return json.loads(path.read_text())
    except OSError:
        raise ValueError(f"{folder} is not a trained agent folder (no config.json)") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from None
