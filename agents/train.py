"""``fara-gym train``: Stable-Baselines3 agents, pure or residual on top of AFxTSMC.

Hyperparameters come from ``agents/hyperparams/<algo>.yml`` (one block per mode, RL-Zoo
style) or a file given with ``--hyperparams``, and ``--set key=value`` overrides any key
(dotted for nested ones: ``--set wrapper.action_repeat=20``). The output folder holds
``model.zip``, ``vecnormalize.pkl`` (observation statistics), ``config.json`` (the fully
resolved configuration, which ``fara-gym evaluate`` reads back), ``checkpoints/``
(``step_<n>/`` folders, each complete or absent: model, replay buffer, normalisation and
random generators, for an exact ``--resume``; see ``agents.checkpoints``), ``eval/`` (periodic evaluation) and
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
    from agents.checkpoints import check_hyperparams

    return check_hyperparams(hp)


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
        from agents.checkpoints import RecordResetRng

        return lambda: Monitor(RecordResetRng.wrap(
            make_env(names[i % len(names)], mode, hp.get("wrapper", {}), hp.get("env", {}))))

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
    from agents import checkpoints as ckpt
    from fara_gym.validation import check_output_dir, check_seed

    names = scenario_names(scenario)
    check_seed("--seed", seed)
    hp = load_hyperparams(algo, mode, hyperparams,
                          [*(overrides or []), *([f"n_envs={n_envs}"] if n_envs is not None else [])])
    out = check_output_dir("--out", out)
    ckpt_dir = out / "checkpoints"
    identity = {"mode": mode, "algo": algo, "scenario": scenario, "seed": seed, "hyperparams": hp}
    latest = ckpt.latest(ckpt_dir) if resume else None
    if resume:
        if latest is None:
            bad = ckpt.damaged(ckpt_dir)
            raise ValueError(f"--resume: no checkpoint in {ckpt_dir} is complete"
                             + (f" (damaged: {', '.join(bad)})" if bad else ""))
        ckpt.check_resume(latest[1]["identity"], identity, out)
        if latest[1]["steps"] > timesteps:
            raise ValueError(f"--timesteps {timesteps} is the run's total and lies below its "
                             f"checkpoint at {latest[1]['steps']} steps; give at least that")
        if algo != "ppo" and "replay_buffer.pkl" not in latest[1]["files"]:
            raise ValueError(f"--resume: {latest[0]} has no replay buffer; an off-policy run "
                             f"would restart its buffer empty")
    elif (out / "model.zip").exists() or ckpt.latest(ckpt_dir) is not None:
        raise ValueError(f"{out} already holds a training run; choose another --out or pass --resume")
    # Build one env now: the env and wrapper options are validated before any training.
    for name in names:
        make_env(name, mode, hp.get("wrapper", {}), hp.get("env", {})).close()

    import torch
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)  # small nets: threads cost more than they give; 2 runs share 2 cores
    # --timesteps is the run's total number of agent steps; a resumed run may raise it.
    config = {"mode": mode, "algo": algo, "timesteps": timesteps, "seed": seed,
              "scenario": scenario, "hyperparams": hp}

    hp = copy.deepcopy(hp)
    n_envs = hp.pop("n_envs", 1)
    normalize = hp.pop("normalize_obs", True)
    hp.pop("wrapper", None), hp.pop("env", None), hp.pop("batched", None)
    noise_std = hp.pop("action_noise_std", None)
    venv = _vec_env(scenario, mode, config["hyperparams"], seed, n_envs)
    eval_env = _vec_env(names[-1], mode, config["hyperparams"], seed + 1000, 1)
    if normalize:
        if latest is not None:
            venv = VecNormalize.load(str(latest[0] / "vecnormalize.pkl"), venv)
        else:
            venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0)
        eval_env = VecNormalize(eval_env, norm_obs=True, norm_reward=False, clip_obs=10.0, training=False)
    cls = {"sac": SAC, "td3": TD3, "ppo": PPO}[algo]
    if algo == "td3" and noise_std:
        hp["action_noise"] = NormalActionNoise(np.zeros(3), noise_std * np.ones(3))
    if latest is not None:
        model = cls.load(str(latest[0] / "model.zip"), env=venv, tensorboard_log=str(out / "tb"))
        if algo != "ppo":
            model.load_replay_buffer(str(latest[0] / "replay_buffer.pkl"))
    else:
        try:
            model = cls("MlpPolicy", venv, seed=seed, verbose=0, tensorboard_log=str(out / "tb"), **hp)
        except (TypeError, ValueError, AssertionError) as exc:  # SB3 on a bad key or value
            venv.close(), eval_env.close()
            raise ValueError(f"hyperparameters rejected by {cls.__name__}: {exc}") from None
        if mode == "residual":
            zero_last_layer(model, algo)
    # Files only now, when every input has been accepted.
    out.mkdir(parents=True, exist_ok=True)
    ckpt.remove_torn(ckpt_dir)
    for stale in out.glob(".tmp_*"):  # _save_atomically's temporaries from a killed run
        stale.unlink()
    write_json(out / "config.json", config)
    callbacks = CallbackList([
        ckpt.callback(BaseCallback, ckpt_dir, checkpoint_freq, identity,
                      start=latest[1]["steps"] if latest else 0),
        EvalCallback(eval_env, n_eval_episodes=eval_episodes, eval_freq=max(eval_freq // n_envs, 1),
                     log_path=str(out / "eval"), deterministic=True, verbose=0),
    ])
    remaining = timesteps - (latest[1]["steps"] if latest else 0)
    if latest is not None and "rng.pkl" in latest[1]["files"]:
        # Last before learn: the envs back at the checkpoint's episode starts, the random
        # generators at its states (nothing between here and the loop draws from them).
        ckpt.restore(latest[0], model)
    if remaining > 0:
        model.learn(remaining, callback=callbacks, progress_bar=progress_bar,
                    reset_num_timesteps=latest is None, tb_log_name=f"{algo}_{mode}")
    _save_atomically(model, venv if normalize else None, out)
    venv.close()
    eval_env.close()
    return out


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
    from agents.checkpoints import validate_agent_config

    path = Path(folder) / "config.json"
    try:
        return validate_agent_config(json.loads(path.read_text()), path)
    except OSError:
        raise ValueError(f"{folder} is not a trained agent folder (no config.json)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from None
