"""Saved training state that survives a kill: checkpoints complete or absent, an exact
resume, resume refusals, and the checks of a saved agent's ``config.json`` and of
hyperparameter values.

A checkpoint is one folder ``checkpoints/step_<steps>/`` holding ``model.zip``, the
replay buffer (off-policy algorithms), ``vecnormalize.pkl`` (if observations are
normalised), ``rng.pkl`` (the random generators' states) and, written last,
``manifest.json`` (steps, the run's identity, each file's size and SHA-256). It is
written in full into a temporary folder ``.tmp_step_<steps>_<pid>`` and then renamed, so
after a kill at any moment the checkpoint is there complete or not at all; a checkpoint
is deleted (pruned, or replaced by one of the same step) by the same rename first. ``latest``
returns the newest one whose manifest and files verify, skipping a damaged one for the
one before it; ``remove_torn`` deletes the temporaries a kill left.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from agents.config import ALGOS, MODES
from fara_gym.experiments.io import write_json
from fara_gym.validation import ValidationError, check_choice

MANIFEST = "manifest.json"
PREFIX = "step_"
TMP_PREFIX = ".tmp_step_"
KEEP = 2  # newest complete checkpoints kept: a replay buffer is ~18 MB
# What a resumed run must share with the run that wrote the checkpoints.
IDENTITY = ("mode", "algo", "scenario", "seed", "hyperparams")


def validate_agent_config(config: Any, path: Path) -> dict:
    """The ``config.json`` of a saved agent: a mapping with a known mode and algo and a
    hyperparameter mapping (``ValueError`` naming the file and the field otherwise)."""
    if not isinstance(config, dict):
        raise ValidationError(f"{path} must hold a JSON object (mode, algo, hyperparams), "
                              f"got a {type(config).__name__}")
    missing = [k for k in ("mode", "algo", "hyperparams") if k not in config]
    if missing:
        raise ValidationError(f"{path} lacks {', '.join(missing)}: not a trained agent's config")
    check_choice(f"{path}: mode", config["mode"], tuple(MODES))
    check_choice(f"{path}: algo", config["algo"], ALGOS)
    if not isinstance(config["hyperparams"], dict):
        raise ValidationError(f"{path}: hyperparams must be a mapping, got {config['hyperparams']!r}")
    if "scenario" in config and not isinstance(config["scenario"], str):
        raise ValidationError(f"{path}: scenario must be a string, got {config['scenario']!r}")
    return config


def check_resume(saved: dict, requested: dict, out: Path) -> None:
    """Refuse to resume a run under other settings than it was started with. ``timesteps``
    is the run's total: it may be raised to train on, but not below the checkpoint."""
    requested = json.loads(json.dumps(requested))  # as it reads back from the manifest
    changed = [k for k in IDENTITY if saved.get(k) != requested.get(k)]
    if changed:
        what = "; ".join(f"{k}: {saved.get(k)!r} in {out}/config.json, {requested.get(k)!r} now"
                         for k in changed)
        raise ValidationError(f"--resume continues the run in {out} with its own settings, "
                              f"but these differ: {what}. Start a new run with another --out")


# ---------------------------------------------------------------- writing
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save(folder: Path, steps: int, model: Any, venv_norm: Any, identity: dict,
         rng: dict | None = None) -> Path:
    """Write one checkpoint of ``model`` at ``steps`` (with its replay buffer if it has one,
    and ``venv_norm``'s statistics if given) complete-or-absent; prune old ones."""
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f"{TMP_PREFIX}{steps}_{os.getpid()}"
    final = folder / f"{PREFIX}{steps:012d}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        _write(tmp, steps, model, venv_norm, identity, rng)
    except BaseException:  # a full disk, say: no torn temporary left behind
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if final.exists():  # a checkpoint of the same step from an earlier attempt
        _discard(final)
    os.rename(tmp, final)
    _fsync_dir(folder)
    prune(folder)
    return final


def _write(tmp: Path, steps: int, model: Any, venv_norm: Any, identity: dict,
           rng: dict | None) -> None:
    """A checkpoint's files into ``tmp``, the manifest last."""
    model.save(str(tmp / "model.zip"))
    files = ["model.zip"]
    if hasattr(model, "replay_buffer") and getattr(model, "replay_buffer", None) is not None:
        model.save_replay_buffer(str(tmp / "replay_buffer.pkl"))
        files.append("replay_buffer.pkl")
    if venv_norm is not None:
        venv_norm.save(str(tmp / "vecnormalize.pkl"))
        files.append("vecnormalize.pkl")
    if rng is not None:
        import pickle

        with open(tmp / "rng.pkl", "wb") as f:
            pickle.dump(rng, f)
        files.append("rng.pkl")
    manifest = {"steps": int(steps), "identity": identity,
                "exact": bool(rng is not None and rng["exact"]),
                "files": {f: {"bytes": (tmp / f).stat().st_size, "sha256": _sha256(tmp / f)}
                          for f in files}}
    for f in files:  # the data on disk before the manifest that vouches for it
        with open(tmp / f, "rb") as fh:
            os.fsync(fh.fileno())
    write_json(tmp / MANIFEST, manifest)
    _fsync_dir(tmp)


def prune(folder: Path, keep: int = KEEP) -> None:
    complete = [p for p, _ in _complete(folder)]
    for old in complete[:-keep]:
        _discard(old)


def _discard(path: Path) -> None:
    """Delete a checkpoint folder complete-or-absent too: renamed to a temporary first (one
    atomic step), then removed. A kill inside ``shutil.rmtree`` of the folder itself would
    leave a ``step_`` folder with some files gone — a checkpoint that no longer verifies
    under its final name; the temporary is what ``remove_torn`` deletes."""
    doomed = path.with_name(f"{TMP_PREFIX}discard_{path.name}_{os.getpid()}")
    if doomed.exists():
        shutil.rmtree(doomed, ignore_errors=True)
    os.rename(path, doomed)
    shutil.rmtree(doomed, ignore_errors=True)


def remove_torn(folder: Path) -> list[str]:
    """Delete the temporaries of checkpoints that a kill interrupted."""
    removed = []
    if folder.is_dir():
        for p in folder.glob(f"{TMP_PREFIX}*"):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p.name)
    return removed


# ---------------------------------------------------------------- reading
def verify(path: Path) -> dict | None:
    """The manifest of a complete, intact checkpoint folder, else None."""
    try:
        manifest = json.loads((path / MANIFEST).read_text())
        files = manifest["files"]
        int(manifest["steps"])
        for name, meta in files.items():
            f = path / name
            if not f.is_file() or f.stat().st_size != meta["bytes"] or _sha256(f) != meta["sha256"]:
                return None
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return manifest


def _complete(folder: Path) -> list[tuple[Path, dict]]:
    found = []
    if folder.is_dir():
        for p in sorted(folder.glob(f"{PREFIX}*")):
            if p.is_dir() and (m := verify(p)) is not None:
                found.append((p, m))
    return sorted(found, key=lambda pm: pm[1]["steps"])


def latest(folder: Path) -> tuple[Path, dict] | None:
    """The newest checkpoint that verifies: ``(folder, manifest)``, or None."""
    found = _complete(folder)
    return found[-1] if found else None


def damaged(folder: Path) -> list[str]:
    """Names of checkpoint folders that do not verify (reported when resuming)."""
    ok = {p for p, _ in _complete(folder)}
    return [p.name for p in sorted(folder.glob(f"{PREFIX}*")) if p not in ok] if folder.is_dir() else []


def callback(base: type, folder: Path, save_freq: int, identity: dict,
             start: int = 0) -> Any:
    """An SB3 callback (subclass of ``base``, SB3's ``BaseCallback``) that saves a
    checkpoint once ``save_freq`` agent steps (summed over envs) have passed since the last.

    Saved between two iterations of SB3's loop (at the start of a rollout: the previous
    transition stored, the gradient steps done) and, for off-policy algorithms, only when
    every env has just started an episode: then the envs' state is their reset state,
    which a resumed run recreates exactly, and with the random generators' states saved
    too (``rng.pkl``) the resumed run continues bit for bit as the uninterrupted one
    would have (tested). PPO's rollouts rarely end on an episode boundary, so its
    checkpoints are taken when due and resume with fresh episodes (``exact: false``).
    """

    class AtomicCheckpoints(base):
        def _init_callback(self) -> None:
            self._due = start + save_freq
            self._boundary = False

        def _on_step(self) -> bool:
            self._boundary = bool(np.all(self.locals.get("dones", False)))
            return True

        def _on_rollout_start(self) -> None:
            m = self.model
            off_policy = hasattr(m, "replay_buffer")
            if m.num_timesteps >= self._due and (self._boundary or not off_policy):
                save(folder, m.num_timesteps, m, m.get_vec_normalize_env(), identity,
                     rng=capture_rng(m, exact=self._boundary))
                self._due = m.num_timesteps + save_freq

    return AtomicCheckpoints(verbose=0)


# ---------------------------------------------------------------- exact resume
class RecordResetRng:
    """``wrap(env)``: a Gymnasium wrapper that remembers its env's generator state at the
    start of each reset, so that a resumed run can redo the latest reset exactly (a
    random reference or start is drawn there)."""

    @staticmethod
    def wrap(env: Any) -> Any:
        import gymnasium as gym

        class _Recorder(gym.Wrapper):
            reset_rng_state = None

            def reset(self, **kwargs):
                self.reset_rng_state = self.unwrapped.np_random.bit_generator.state
                return self.env.reset(**kwargs)

            def restore_reset_rng(self, state) -> None:
                self.unwrapped.np_random.bit_generator.state = state

        return _Recorder(env)


def capture_rng(model: Any, exact: bool) -> dict:
    """The random generators' states that the rest of a run draws from."""
    import random

    import torch

    return {"exact": bool(exact), "torch": torch.get_rng_state(), "numpy": np.random.get_state(),
            "python": random.getstate(),
            "env_reset": model.get_env().get_attr("reset_rng_state")}


def restore(path: Path, model: Any) -> bool:
    """Put a freshly built training env and the loaded ``model`` back into the state the
    checkpoint at ``path`` was taken in; True if that is exact (see ``callback``)."""
    import pickle
    import random

    import torch

    with open(path / "rng.pkl", "rb") as f:
        state = pickle.load(f)
    venv = model.get_env()
    norm = model.get_vec_normalize_env()
    venv.unwrapped._reset_seeds()  # the saved episodes were not reset with the seed
    for i, st in enumerate(state["env_reset"]):
        if st is not None:
            venv.env_method("restore_reset_rng", st, indices=[i])
    if norm is not None:
        norm.training = False  # the statistics are the checkpoint's; this reset adds nothing
    obs = venv.reset()
    if norm is not None:
        norm.training = True
    exact = bool(state["exact"]) and np.array_equal(obs, model._last_obs)
    if not exact:  # continue from fresh episodes
        model._last_obs = obs
        model._last_episode_starts = np.ones(venv.num_envs, dtype=bool)
        if norm is not None:
            model._last_original_obs = norm.get_original_obs()
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    return exact


# ---------------------------------------------------------------- hyperparameter values
def check_hyperparams(hp: dict) -> dict:
    """Values of the known keys of a hyperparameter block (``ValueError`` naming the key);
    the table lives with the training config (``agents.config.check_hyperparams``), which
    applies it to every ``TrainConfig`` however it is built."""
    from agents.config import check_hyperparams as check

    return check(hp)
