"""``fara-gym train``: Stable-Baselines3 agents, pure or residual on top of a base controller.

Hyperparameters come from ``agents/hyperparams/<algo>.yml`` (or ``--hyperparams FILE``),
written in RL Baselines3 Zoo's own format: one block per env id (``FaraAT2Residual-v0``,
``FaraAT2Pure-v0``), the Zoo's keys (``n_timesteps``, ``policy``, ``n_envs``, ``normalize``,
``env_kwargs``, ``env_wrapper``, ``noise_type``/``noise_std``) and the algorithm's own
arguments; the same file trains with ``python -m rl_zoo3.train``. ``--set key=value``
overrides any key (dotted for nested ones: ``--set env_kwargs.action_repeat=20``); keys and
values are checked by ``agents.config.TrainConfig`` before any work.

The output folder holds ``model.zip``, ``vecnormalize.pkl`` (SB3's ``VecNormalize``
statistics), ``config.json`` (the resolved block, base controller included, which
``fara-gym evaluate`` reads back), ``checkpoints/`` (``step_<n>/`` folders, each complete
or absent: model, replay buffer, normalisation and random generators, for an exact
``--resume``; see ``agents.checkpoints``), ``eval/`` (periodic evaluation) and ``tb/``
(TensorBoard logs).
"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents.config import ALGOS, MODES, TrainConfig, algo_class, apply_overrides
from fara_gym.validation import check_choice
from agents.envs import build_agent_env, make_agent_env
from agents.scenarios import scenario_names
from fara_gym.experiments.io import write_json

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"


def load_hyperparams(algo: str, mode: str, path: str | Path | None = None,
                     overrides: list[str] | None = None) -> TrainConfig:
    """The validated block of ``MODES[mode]`` in an RL-Zoo file; ``ValueError`` on a bad
    file, an unknown key or a badly typed value."""
    check_choice("algo", algo, ALGOS)
    check_choice("mode", mode, MODES)
    path = Path(path) if path else HYPERPARAMS_DIR / f"{algo}.yml"
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ValueError(f"cannot read hyperparameter file {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"hyperparameter file {path} is not valid YAML: {exc}") from None
    env_id = MODES[mode]
    if not isinstance(data, dict) or env_id not in data or not isinstance(data[env_id], dict):
        found = sorted(data) if isinstance(data, dict) else []
        raise ValueError(f"hyperparameter file {path} has no mapping for {env_id} (mode {mode!r}); "
                         f"its top-level keys are {found}")
    # TrainConfig checks the values' ranges itself (agents.config.HYPERPARAM_CHECKS).
    return TrainConfig.from_block(algo, mode, apply_overrides(data[env_id], overrides or []))


def make_env(scenario: str, mode: str, wrapper: dict | None = None, env_options: dict | None = None):
    """One wrapped env of ``scenario``: ``gym.make(MODES[mode], scenario=..., **wrapper, **env)``
    without the registry (a thunk-friendly factory for vector envs)."""
    return make_agent_env(mode, scenario=scenario, **(wrapper or {}), **(env_options or {}))


def _env_wrapper(spec: Any):
    """The Zoo's ``env_wrapper``: a dotted class name, a {name: kwargs} mapping, or a list."""
    if spec is None:
        return None
    import importlib

    items = spec if isinstance(spec, list) else [spec]
    wrappers = []
    for item in items:
        name, kwargs = (next(iter(item.items())) if isinstance(item, dict) else (item, {}))
        module, _, cls = str(name).rpartition(".")
        try:
            wrappers.append((getattr(importlib.import_module(module), cls), kwargs or {}))
        except (ImportError, AttributeError, ValueError):
            raise ValueError(f"env_wrapper {name!r} is not an importable class") from None

    def apply(env):
        for cls, kwargs in wrappers:
            env = cls(env, **kwargs)
        return env

    return apply


def build_vec_env(scenario: str, cfg: TrainConfig, seed: int, n_envs: int, batched: bool = True,
             log=print):
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    names = scenario_names(scenario)
    if n_envs > 1 and batched and not cfg.env_wrapper:
        # N arms in one PyBullet world, the base controller batched over them.
        from agents.sb3_vec import make_vec_env
        from agents.vector_residual import unbatched_reason

        _, config, env_options = cfg.split_env_kwargs()
        reason = unbatched_reason(config)
        if reason is None:
            return make_vec_env(names, cfg.mode, config, env_options, seed, n_envs)
        log(f"fara-gym train: {n_envs} envs on the per-env path: {reason}")
    wrapper = _env_wrapper(cfg.env_wrapper)

    from agents.checkpoints import RecordResetRng

    def thunk(i):
        def make():
            env = Monitor(RecordResetRng.wrap(
                build_agent_env(cfg.mode, names[i % len(names)], cfg.residual, cfg.env_options)))
            return wrapper(env) if wrapper else env
        return make

    # Off-policy updates dominate the cost; subprocesses only pay for themselves from 4 envs.
    cls = SubprocVecEnv if n_envs >= 4 else DummyVecEnv
    venv = cls([thunk(i) for i in range(n_envs)])
    venv.seed(seed)
    return venv


def resolve_policy(name: str) -> Any:
    """``MlpPolicy`` (SB3's alias) or a dotted class path, as the Zoo resolves it."""
    if "." not in name:
        return name
    import importlib

    module, _, cls = name.rpartition(".")
    try:
        return getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError):
        raise ValueError(f"policy {name!r} is not an importable class") from None


def _final_model_steps(out: Path) -> int | None:
    """Agent steps of the finished run in ``out`` (its ``model.zip``), or None."""
    if not (out / "model.zip").is_file():
        return None
    try:
        return int(json.loads((out / "config.json").read_text())["trained_timesteps"])
    except (OSError, KeyError, ValueError, TypeError):
        return None  # read from the model after loading


def train(mode: str, algo: str, timesteps: int | None, seed: int, out: str | Path,
          scenario: str | None = None, hyperparams: str | Path | None = None,
          overrides: list[str] | None = None, eval_freq: int = 5000, eval_episodes: int = 1,
          checkpoint_freq: int = 5000, resume: bool = False, progress_bar: bool = True,
          log=print, snapshot_steps: tuple[int, ...] = (), n_envs: int | None = None,
          batched: bool = True) -> Path | None:
    """Train one agent; return the output folder (None if there was nothing to train).

    ``snapshot_steps``: agent steps at which the agent is also saved as ``out/budget_<n>/``
    (``_snapshots``), for a learning curve from one run.

    ``timesteps`` (default: the file's ``n_timesteps``) is the total number of agent steps:
    on ``resume`` training continues up to it, and a folder that already has that many
    steps is reported (through ``log``) and left untouched. Every input is validated
    before any work.
    """
    check_choice("mode", mode, MODES)
    if timesteps is not None and not (isinstance(timesteps, int) and timesteps > 0):
        raise ValueError(f"timesteps must be a positive integer, got {timesteps!r}")
    from agents import checkpoints as ckpt
    from fara_gym.validation import check_output_dir, check_seed

    check_seed("--seed", seed)
    if not all(isinstance(n, (int, np.integer)) and n > 0 for n in snapshot_steps):
        raise ValueError(f"snapshot_steps must be positive agent steps, got {snapshot_steps!r}")
    cfg = load_hyperparams(algo, mode, hyperparams,
                           [*(overrides or []), *([f"n_envs={n_envs}"] if n_envs is not None else [])])
    scenario = scenario or cfg.env_kwargs.get("scenario", "paper")
    names = scenario_names(scenario)
    timesteps = timesteps or cfg.n_timesteps
    out = check_output_dir("--out", out)
    ckpt_dir = out / "checkpoints"
    # The resolved block as config.json records it (the scenario given on the command line
    # included); what a resumed run must share with the run it continues.
    block = copy.deepcopy(cfg.to_block())
    if scenario != cfg.env_kwargs.get("scenario"):
        block["env_kwargs"] = {**block["env_kwargs"], "scenario": scenario}
    identity = {"mode": mode, "algo": algo, "scenario": scenario, "seed": seed,
                "hyperparams": block}
    latest = ckpt.latest(ckpt_dir) if resume else None
    final_steps = _final_model_steps(out) if resume else None
    if resume:
        bad = ckpt.damaged(ckpt_dir) if latest is None else []
        if latest is None and (bad or not (out / "model.zip").is_file()):
            # Damaged checkpoints are not skipped for the final model: that would continue
            # an off-policy run with an empty replay buffer without being asked to.
            raise ValueError(f"--resume: no checkpoint in {ckpt_dir} is complete"
                             + (f" (damaged: {', '.join(bad)}; remove them to continue from "
                                f"model.zip with an empty replay buffer)" if bad else
                                f", and {out} has no model.zip to continue from"))
        if latest is not None:
            ckpt.check_resume(latest[1]["identity"], identity, out)
        else:
            ckpt.check_resume(_saved_identity(out), identity, out)
        finished = final_steps is not None and final_steps >= timesteps
        if latest is not None and not finished:
            if latest[1]["steps"] > timesteps:
                raise ValueError(f"--timesteps {timesteps} is the run's total and lies below its "
                                 f"checkpoint at {latest[1]['steps']} steps; give at least that")
            if algo != "ppo" and "replay_buffer.pkl" not in latest[1]["files"]:
                raise ValueError(f"--resume: {latest[0]} has no replay buffer; an off-policy run "
                                 f"would restart its buffer empty")
    elif (out / "model.zip").exists() or ckpt.latest(ckpt_dir) is not None:
        raise ValueError(f"{out} already holds a training run; choose another --out or pass --resume")
    # Build one env per scenario now: env and wrapper options are validated before training.
    for name in names:
        build_agent_env(mode, name, cfg.residual, cfg.env_options).close()
    policy = resolve_policy(cfg.policy)
    _env_wrapper(cfg.env_wrapper)  # an unimportable wrapper fails here, before any work

    import torch
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)  # small nets: threads cost more than they give; 2 runs share 2 cores
    cls = algo_class(algo)
    if resume and (out / "model.zip").is_file() and final_steps is None:
        final_steps = int(cls.load(str(out / "model.zip"), device="cpu").num_timesteps)
    if final_steps is not None and final_steps >= timesteps:
        log(f"fara-gym train: {out} already has {final_steps} agent steps >= --timesteps "
            f"{timesteps} (a total, not an increment); nothing to train, nothing rewritten")
        return None
    # Continue from the newest complete checkpoint; a run shorter than --checkpoint-freq
    # has none, and continues from its final model.zip (without its replay buffer, which
    # only checkpoints keep: said below).
    source = None
    if latest is not None:
        source = {"model": latest[0] / "model.zip", "steps": latest[1]["steps"],
                  "vecnormalize": latest[0] / "vecnormalize.pkl",
                  "replay_buffer": latest[0] / "replay_buffer.pkl" if algo != "ppo" else None}
    elif resume:
        source = {"model": out / "model.zip", "steps": final_steps,
                  "vecnormalize": out / "vecnormalize.pkl", "replay_buffer": None}
        if algo != "ppo":
            log(f"fara-gym train: {out} has no checkpoint; continuing from its model.zip with "
                f"an empty replay buffer (checkpoints keep the buffer)")

    config = {"mode": mode, "algo": algo, "env_id": MODES[mode], "timesteps": timesteps,
              "seed": seed, "scenario": scenario, "hyperparams": block}
    venv = build_vec_env(scenario, cfg, seed, cfg.n_envs, batched, log=log)
    eval_env = build_vec_env(names[-1], cfg, seed + 1000, 1)
    normalize = cfg.normalize is not False
    if normalize:
        norm_kwargs = cfg.normalize if isinstance(cfg.normalize, dict) else {}
        if "gamma" in cfg.algo_kwargs:
            norm_kwargs = {**norm_kwargs, "gamma": cfg.algo_kwargs["gamma"]}  # as the Zoo does
        if source is not None and source["vecnormalize"].is_file():
            venv = VecNormalize.load(str(source["vecnormalize"]), venv)
        else:
            venv = VecNormalize(venv, **norm_kwargs)
        eval_env = VecNormalize(eval_env, **{**norm_kwargs, "norm_reward": False, "training": False})
    hp = copy.deepcopy(cfg.algo_kwargs)  # SB3 adds keys to policy_kwargs in place
    if cfg.noise_type is not None:
        noise = NormalActionNoise if cfg.noise_type == "normal" else OrnsteinUhlenbeckActionNoise
        hp["action_noise"] = noise(np.zeros(3), cfg.noise_std * np.ones(3))
    if source is not None:
        model = cls.load(str(source["model"]), env=venv, tensorboard_log=str(out / "tb"))
        buffer = source["replay_buffer"]
        if buffer is not None and algo != "ppo" and buffer.is_file():
            model.load_replay_buffer(str(buffer))
    else:
        try:
            model = cls(policy, venv, seed=seed, verbose=0, tensorboard_log=str(out / "tb"), **hp)
        except (TypeError, ValueError, AssertionError) as exc:  # SB3 on a bad key or value
            venv.close(), eval_env.close()
            raise ValueError(f"hyperparameters rejected by {cls.__name__}: {exc}") from None
    # Files only now, when every input has been accepted.
    out.mkdir(parents=True, exist_ok=True)
    ckpt.remove_torn(ckpt_dir)
    for stale in out.glob(".tmp_*"):  # _save_atomically's temporaries from a killed run
        stale.unlink()
    write_json(out / "config.json", config)
    callbacks = CallbackList([
        ckpt.callback(BaseCallback, ckpt_dir, checkpoint_freq, identity,
                      start=source["steps"] if source else 0),
        EvalCallback(eval_env, n_eval_episodes=eval_episodes, eval_freq=max(eval_freq // cfg.n_envs, 1),
                     log_path=str(out / "eval"), deterministic=True, verbose=0),
        _snapshots(BaseCallback, out, snapshot_steps, config),
    ])
    done = source["steps"] if source else 0
    if latest is not None and "rng.pkl" in latest[1]["files"]:
        # Last before learn: the envs back at the checkpoint's episode starts, the random
        # generators at its states (nothing between here and the loop draws from them).
        ckpt.restore(latest[0], model)
    model.learn(timesteps - done, callback=callbacks, progress_bar=progress_bar,
                reset_num_timesteps=source is None, tb_log_name=f"{algo}_{mode}")
    _save_atomically(model, venv if normalize else None, out)
    write_json(out / "config.json", {**config, "trained_timesteps": int(model.num_timesteps)})
    venv.close()
    eval_env.close()
    return out


def _snapshots(base: type, out: Path, steps: tuple[int, ...], config: dict) -> Any:
    """An SB3 callback that saves the agent as it is at each of ``steps`` agent steps
    (summed over envs) into ``out/budget_<n>/`` (model.zip, vecnormalize.pkl, config.json
    with ``timesteps = n``; config last, so its presence marks a complete folder). Taken at
    the first step at or past each ``n`` (exactly ``n`` when ``n_envs`` divides it); not a
    resume checkpoint (no replay buffer)."""
    todo = sorted(set(int(n) for n in steps))

    class Snapshots(base):
        def _on_step(self) -> bool:
            while todo and self.model.num_timesteps >= todo[0]:
                n = todo.pop(0)
                dest = out / f"budget_{n}"
                if not (dest / "config.json").is_file():
                    dest.mkdir(parents=True, exist_ok=True)
                    _save_atomically(self.model, self.model.get_vec_normalize_env(), dest)
                    write_json(dest / "config.json", {**config, "timesteps": n})
            return True

    return Snapshots(verbose=0)


def _saved_identity(out: Path) -> dict:
    """The identity (``agents.checkpoints.IDENTITY``) of the run whose config.json is in ``out``."""
    config = load_config(out)
    return {k: config.get(k) for k in ("mode", "algo", "scenario", "seed", "hyperparams")}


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
    from agents.checkpoints import validate_agent_config

    try:
        return validate_agent_config(json.loads(path.read_text()), path)
    except OSError:
        raise ValueError(f"{folder} is not a trained agent folder (no config.json)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from None
