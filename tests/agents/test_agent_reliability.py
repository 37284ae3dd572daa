"""Issue 17 on the agent side: evaluate's unique labels and folder checks, train's
refusals (nothing written), kill-safe checkpoints and the resume refusals."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents import checkpoints as ckpt  # noqa: E402
from agents.evaluate import agent_labels, evaluate  # noqa: E402
from agents.train import train  # noqa: E402
from fara_app.cli import main  # noqa: E402

FAST = ["env_kwargs.episode_length_s=0.3", "learning_starts=50", "policy_kwargs.net_arch=[16, 16]"]


def _train(out, steps=100, **kw):
    args = {"mode": "residual", "algo": "sac", "timesteps": steps, "seed": 0, "out": out,
            "scenario": "paper", "overrides": FAST, "eval_freq": 10_000, "checkpoint_freq": 50,
            "progress_bar": False, **kw}
    return train(**args)


@pytest.fixture(scope="module")
def agent(tmp_path_factory):
    return _train(tmp_path_factory.mktemp("agents") / "agent")


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


# ---------------------------------------------------------------- evaluate: labels
def test_two_agents_with_the_same_folder_name_get_two_rows(agent, tmp_path):
    a, b = tmp_path / "seedA" / "agent", tmp_path / "seedB" / "agent"
    shutil.copytree(agent, a)
    shutil.copytree(agent, b)
    res = evaluate("paper", ["A4"], [str(a), str(b)], episodes=1, out=tmp_path / "ev",
                   duration_s=0.05, progress=False)
    assert list(res["candidates"]) == ["A4", "seedA/agent", "seedB/agent"]
    md = (tmp_path / "ev" / "evaluation.md").read_text()
    assert "| seedA/agent |" in md and "| seedB/agent |" in md


def test_labels_by_hand():
    assert agent_labels(["/r/x/agent", "/r/y/agent", "/r/z/other"]) == ["x/agent", "y/agent", "other"]
    assert agent_labels(["/r/a/b/agent", "/r/c/b/agent"]) == ["a/b/agent", "c/b/agent"]
    assert agent_labels(["/r/A4"], taken=["A4"]) == ["r/A4"]  # not the controller's row


LABEL_CASES = [
    ("controller twice", ["A4", "A4"], [], "'A4' more than once"),
    ("controller thrice, different order", ["A1", "A4", "A1"], [], "'A1' more than once"),
    ("agent twice", [], ["{agent}", "{agent}"], "more than once"),
    ("agent twice, spelled differently", [], ["{agent}", "{agent}/../agent"], "more than once"),
    ("agent twice, trailing slash", [], ["{agent}", "{agent}/"], "more than once"),
]


@pytest.mark.parametrize("case, controllers, agents, match", LABEL_CASES, ids=[c[0] for c in LABEL_CASES])
def test_a_candidate_given_twice_is_refused_before_any_episode(case, controllers, agents, match,
                                                               agent, tmp_path):
    agents = [a.replace("{agent}", str(agent)) for a in agents]
    with pytest.raises(ValueError, match=match):
        evaluate("paper", controllers, agents, episodes=1, out=tmp_path / "ev", progress=False)
    assert not (tmp_path / "ev").exists()


def _break_config_list(folder):
    (folder / "config.json").write_text("[1, 2]")


def _break_config_key(folder):
    cfg = json.loads((folder / "config.json").read_text())
    del cfg["hyperparams"]
    (folder / "config.json").write_text(json.dumps(cfg))


def _break_config_mode(folder):
    cfg = json.loads((folder / "config.json").read_text())
    cfg["mode"] = "hybrid"
    (folder / "config.json").write_text(json.dumps(cfg))


def _truncate_norm(folder):
    p = folder / "vecnormalize.pkl"
    p.write_bytes(p.read_bytes()[:100])


def _garbage_norm(folder):
    (folder / "vecnormalize.pkl").write_bytes(b"not a pickle at all")


def _empty_norm(folder):
    (folder / "vecnormalize.pkl").write_bytes(b"")


FOLDER_CASES = [
    ("config a list", _break_config_list, "must hold a JSON object"),
    ("config lacks a key", _break_config_key, "lacks hyperparams"),
    ("config unknown mode", _break_config_mode, "mode"),
    ("vecnormalize truncated", _truncate_norm, "cannot load"),
    ("vecnormalize garbage", _garbage_norm, "cannot load"),
    ("vecnormalize empty", _empty_norm, "cannot load"),
]


@pytest.mark.parametrize("case, breaker, match", FOLDER_CASES, ids=[c[0] for c in FOLDER_CASES])
def test_a_broken_agent_folder_is_found_before_any_episode(case, breaker, match, agent, tmp_path,
                                                           capsys, monkeypatch):
    bad = tmp_path / "bad"
    shutil.copytree(agent, bad)
    breaker(bad)
    monkeypatch.chdir(tmp_path)
    before = _tree(tmp_path)
    # A4 first: if anything ran before the agent was checked, its episode would be first.
    assert main(["evaluate", "--controllers", "A4", "--agent", str(bad), "--out", "ev",
                 "--duration", "0.05"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0] and "Traceback" not in err[0], err
    assert _tree(tmp_path) == before


@pytest.mark.parametrize("argv, match", [
    (["--seed", "-1"], "--seed"),
    (["--seed", str(2**32)], "--seed"),
    (["--seed", str(2**32 - 1), "--episodes", "2"], "last episode"),
    (["--initial-noise", "-0.1"], "--initial-noise"),
    (["--initial-noise", "nan"], "--initial-noise"),
    (["--duration", "1e12"], "duration"),
    (["--controllers", "A4,,A4"], "more than once"),
])
def test_evaluate_cli_refusals(argv, match, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    if "--controllers" not in argv:
        argv = ["--controllers", "A4", *argv]
    assert main(["evaluate", "--out", "ev", *argv]) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err, err
    assert _tree(tmp_path) == set()


# ---------------------------------------------------------------- train: refusals leave nothing
TRAIN_CASES = [
    ("learning_rate text", ["--set", "learning_rate=abc"], "learning_rate"),
    ("gamma 2", ["--set", "gamma=2"], "gamma"),
    ("gamma text", ["--set", "gamma=high"], "gamma"),
    ("batch_size float", ["--set", "batch_size=2.5"], "batch_size"),
    ("normalize text", ["--set", "normalize=no thanks"], "normalize"),
    ("normalize int", ["--set", "normalize=1"], "normalize"),
    ("friction none", ["--set", "env_kwargs.friction=none"], "friction"),
    ("disturbance text", ["--set", "env_kwargs.disturbance=maybe"], "disturbance"),
    ("disturbance nan", ["--set", "env_kwargs.disturbance=.nan"], "disturbance"),
    ("disturbance list", ["--set", "env_kwargs.disturbance=[0, 0, 0]"], "disturbance"),
    ("bogus key", ["--set", "bogus_key=1"], "bogus_key"),
    ("seed -1", ["--seed", "-1"], "--seed"),
    ("resume nothing", ["--resume"], "no checkpoint"),
]


@pytest.mark.parametrize("case, argv, match", TRAIN_CASES, ids=[c[0] for c in TRAIN_CASES])
def test_train_refusals_leave_no_files(case, argv, match, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = main(["train", "--out", "run", "--timesteps", "100", "--scenario", "paper",
                 "--no-progress", *argv])
    err = capsys.readouterr().err
    assert code == 2 and match in err and "Traceback" not in err, err
    assert _tree(tmp_path) == set(), "a refused training run left files behind"


@pytest.mark.parametrize("out", ["/sys/fara-gym-run", "/proc/self/fara-gym-run"])
def test_train_refuses_an_unwritable_out_before_any_work(out, tmp_path, capsys, monkeypatch):
    if not Path("/proc/self").exists():
        pytest.skip("no /proc on this platform")
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--out", out, "--timesteps", "100", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "not writable" in err and "Traceback" not in err, err
    assert _tree(tmp_path) == set()


def test_train_refuses_to_train_over_a_finished_run(agent, tmp_path):
    with pytest.raises(ValueError, match="already holds a training run"):
        _train(agent)


# ---------------------------------------------------------------- checkpoints and resume
@pytest.mark.slow  # measured 3.4 s and 7.8 s in two runs on the shared 2-core machine
def test_a_checkpoint_is_complete_or_absent_and_the_newest_complete_one_is_used(tmp_path):
    # Checkpoints every 50 steps, taken at the next episode boundary (0.3 s episodes of 30
    # agent steps, 2 envs: every 60 steps): 60, 120, 180; the newest two are kept.
    out = _train(tmp_path / "run", steps=200)
    folder = out / "checkpoints"
    done = sorted(p.name for p in folder.iterdir())
    assert done == ["step_000000000120", "step_000000000180"]
    for p in folder.iterdir():
        assert set(ckpt.verify(p)["files"]) == {"model.zip", "replay_buffer.pkl", "vecnormalize.pkl",
                                                "rng.pkl"}
    # A torn newest checkpoint (the buffer cut short) is skipped for the one before it,
    # and a temporary folder from a kill is ignored.
    buf = folder / "step_000000000180" / "replay_buffer.pkl"
    buf.write_bytes(buf.read_bytes()[:1000])
    (folder / ".tmp_step_240_999").mkdir()
    (folder / ".tmp_step_240_999" / "model.zip").write_bytes(b"half")
    (out / "model.zip").unlink()
    path, manifest = ckpt.latest(folder)
    assert path.name == "step_000000000120" and manifest["steps"] == 120
    assert ckpt.damaged(folder) == ["step_000000000180"]
    _train(out, steps=200, resume=True)
    from stable_baselines3 import SAC

    assert SAC.load(str(out / "model.zip")).num_timesteps == 200
    assert not (folder / ".tmp_step_240_999").exists()


@pytest.mark.parametrize("change, match", [
    ({"mode": "pure"}, "mode: 'residual'"),
    ({"algo": "td3"}, "algo: 'sac'"),
    ({"scenario": "payload"}, "scenario: 'paper'"),
    ({"seed": 1}, "seed: 0"),
    ({"overrides": [*FAST, "gamma=0.9"]}, "hyperparams"),
    ({"timesteps": 30}, "below its checkpoint"),
])
def test_resume_refuses_changed_settings_and_leaves_config_alone(change, match, agent, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(agent, run)
    (run / "model.zip").unlink()  # as after a kill before the end
    config = (run / "config.json").read_bytes()
    with pytest.raises(ValueError, match=match):
        _train(run, resume=True, **change)
    assert (run / "config.json").read_bytes() == config


def test_resume_refuses_a_checkpoint_without_its_replay_buffer(agent, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(agent, run)
    for p in (run / "checkpoints").glob("step_*/replay_buffer.pkl"):
        p.unlink()  # the manifest lists it: every checkpoint is now incomplete
    with pytest.raises(ValueError, match="no checkpoint .* is complete"):
        _train(run, steps=150, resume=True)


def _wait_for(predicate, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return False


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_training_survives_kills_at_random_moments(tmp_path):
    # Several kill -9 at random moments (seeded), some of them inside a checkpoint write
    # (checkpoints every 50 steps take a sizeable share of this short run); after each,
    # --resume goes on from the newest complete checkpoint, and the run ends at 300 steps
    # with the same networks, bit for bit, as a run never interrupted.
    out = tmp_path / "agent"
    base = [sys.executable, "-m", "fara_app", "train", "--mode", "residual", "--algo", "sac",
            "--scenario", "paper", "--timesteps", "300", "--out", str(out), "--checkpoint-freq", "50",
            "--eval-freq", "10000", "--no-progress", *sum((["--set", s] for s in FAST), [])]
    rng = np.random.default_rng(17)
    kills = 0
    for attempt in range(4):
        argv = base + (["--resume"] if ckpt.latest(out / "checkpoints") else [])
        proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        start_steps = (ckpt.latest(out / "checkpoints") or (None, {"steps": 0}))[1]["steps"]
        # wait until this attempt made progress, then kill a random moment later
        _wait_for(lambda: (ckpt.latest(out / "checkpoints") or (None, {"steps": 0}))[1]["steps"]
                  > start_steps or proc.poll() is not None, 120)
        time.sleep(float(rng.uniform(0.0, 0.6)))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        proc.wait(30)
        if (out / "model.zip").exists():
            break
    assert kills >= 2, "the kills came too late to test anything"
    if not (out / "model.zip").exists():
        done = subprocess.run(base + ["--resume"], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr[-2000:]
    from stable_baselines3 import SAC

    assert SAC.load(str(out / "model.zip")).num_timesteps == 300
    for p in (out / "checkpoints").iterdir():
        assert ckpt.verify(p) is not None, f"{p.name} is not complete"
    _assert_same_model(out / "model.zip", _uninterrupted(300, tmp_path) / "model.zip")


_UNINTERRUPTED: dict = {}


def _uninterrupted(steps, tmp_path, algo="sac", **kw):
    # One uninterrupted reference run per (steps, algo, other arguments) for the whole
    # module: training is deterministic, so every test may compare against the same one.
    key = (steps, algo, repr(sorted(kw.items())))
    if key not in _UNINTERRUPTED or not (_UNINTERRUPTED[key] / "model.zip").is_file():
        _UNINTERRUPTED[key] = _train(tmp_path / f"uninterrupted_{algo}_{steps}_{len(_UNINTERRUPTED)}",
                                     steps=steps, algo=algo, **kw)
    return _UNINTERRUPTED[key]


def _assert_same_model(a, b, algo="sac"):
    import torch
    from stable_baselines3 import SAC, TD3

    cls = {"sac": SAC, "td3": TD3}[algo]
    pa, pb = cls.load(str(a)).policy.state_dict(), cls.load(str(b)).policy.state_dict()
    assert pa.keys() == pb.keys()
    for k in pa:  # bit for bit: the resumed run drew the same numbers in the same order
        assert torch.equal(pa[k], pb[k]), k


# The training distribution on the batched stack (2 arms, sac.yml's n_envs): the resumed
# run redraws the checkpoint's episodes (each arm's reset generator restored); the residual
# acts from 50 ms on, inside the 0.3 s episodes.
SUITE = {"scenario": "suite:train", "overrides": [*FAST, "env_kwargs.active_after_s=0.05"]}


@pytest.mark.slow  # measured 3.8 s (sac), 5.5 s (td3), 10 s (sac, suite) on the shared 2-core machine
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.parametrize("algo, kw", [("sac", {}), ("td3", {}), ("sac", SUITE)],
                         ids=["sac", "td3", "sac-suite"])
def test_a_resumed_run_ends_with_the_same_model_as_an_uninterrupted_one(algo, kw, tmp_path, monkeypatch):
    # Interrupted right after its checkpoint at 120 steps (an exception stands in for the
    # kill), then resumed to 240: the networks equal those of a run never interrupted.
    class Stop(Exception):
        pass

    save = ckpt.save

    def save_then_stop(folder, steps, *a, **k):
        out = save(folder, steps, *a, **k)
        if steps >= 120:
            raise Stop
        return out

    monkeypatch.setattr(ckpt, "save", save_then_stop)
    with pytest.raises(Stop):
        _train(tmp_path / "run", steps=240, algo=algo, **kw)
    monkeypatch.setattr(ckpt, "save", save)
    assert not (tmp_path / "run" / "model.zip").exists()
    _train(tmp_path / "run", steps=240, algo=algo, resume=True, **kw)
    _assert_same_model(tmp_path / "run" / "model.zip",
                       _uninterrupted(240, tmp_path, algo, **kw) / "model.zip", algo)


# A kill at a chosen point inside a checkpoint write, from inside the child process:
# before the manifest (model, buffer and statistics written) or just before the rename.
_KILL_IN_CHECKPOINT = r"""
import os, signal, sys
import agents.checkpoints as ckpt
where, out = sys.argv[1], sys.argv[2]
orig_json, orig_sync = ckpt.write_json, ckpt._fsync_dir
def write_json(path, data):
    if where == "manifest" and data.get("steps") == 120:
        os.kill(os.getpid(), signal.SIGKILL)
    return orig_json(path, data)
def fsync_dir(path):
    if where == "rename" and path.name.startswith(".tmp_step_120_"):
        os.kill(os.getpid(), signal.SIGKILL)
    return orig_sync(path)
ckpt.write_json, ckpt._fsync_dir = write_json, fsync_dir
from agents.train import train
train("residual", "sac", 150, 0, out, "paper", overrides=sys.argv[3:], eval_freq=10_000,
      checkpoint_freq=50, progress_bar=False)
"""


@pytest.mark.slow  # measured 22 s (manifest), 7.6 s (rename) on the shared 2-core machine
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.parametrize("where", ["manifest", "rename"])
def test_a_kill_inside_a_checkpoint_write_leaves_the_previous_one_to_resume_from(where, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-c", _KILL_IN_CHECKPOINT, where, str(out), *FAST],
                          capture_output=True, text=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    folder = out / "checkpoints"
    torn = list(folder.glob(".tmp_step_120_*"))
    assert torn and (torn[0] / "replay_buffer.pkl").is_file()  # the kill came mid-checkpoint
    assert [p.name for p in folder.glob("step_*")] == ["step_000000000060"]
    _train(out, steps=150, resume=True)
    from stable_baselines3 import SAC

    assert SAC.load(str(out / "model.zip")).num_timesteps == 150
    _assert_same_model(out / "model.zip", _uninterrupted(150, tmp_path) / "model.zip")
    assert not list(folder.glob(".tmp_step_*"))
    assert all(ckpt.verify(p) is not None for p in folder.glob("step_*"))


@pytest.mark.parametrize("block, match", [
    ("FaraAT2Residual-v0:\n  n_timesteps: 100\n  policy: MlpPolicy\n  learning_rate: 0.001\n  bogus_key: 1\n", "bogus_key"),
    ("FaraAT2Residual-v0:\n  n_timesteps: 100\n  policy: MlpPolicy\n  gamma: 2\n", "gamma"),
    ("FaraAT2Residual-v0:\n  n_timesteps: 100\n  policy: MlpPolicy\n  normalize: no thanks\n", "normalize"),
    ("FaraAT2Residual-v0:\n  n_timesteps: 100\n  policy: MlpPolicy\n  env_kwargs: {friction: none}\n", "friction"),
    ("FaraAT2Residual-v0:\n  n_timesteps: 100\n  policy: MlpPolicy\n  env_kwargs: {initial_position: [100, 0, 0]}\n", "max_position"),
])
def test_a_hyperparameter_file_with_a_bad_key_or_value_is_refused(block, match, tmp_path, capsys,
                                                                 monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("hp.yml").write_text(block)
    before = _tree(tmp_path)
    code = main(["train", "--out", "run", "--timesteps", "100", "--scenario", "paper",
                 "--hyperparams", "hp.yml", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and match in err and "Traceback" not in err, err
    assert _tree(tmp_path) == before


def test_evaluate_removes_stale_temporaries_of_a_killed_run(tmp_path):
    out = tmp_path / "ev"
    out.mkdir()
    stale = [out / ".evaluation.json.abc.tmp", out / ".evaluation.png.xyz.tmp"]
    for p in stale:
        p.write_bytes(b"torn")
    evaluate("paper", ["A4"], [], episodes=1, out=out, duration_s=0.05, progress=False)
    assert not any(p.exists() for p in stale)
    assert json.loads((out / "evaluation.json").read_text())["candidates"]["A4"]


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_ppo_resumes_from_a_checkpoint_taken_between_rollouts(tmp_path, monkeypatch):
    # PPO's checkpoints fall between rollouts, rarely on an episode boundary: the manifest
    # says so (exact: false) and the resumed run continues from fresh episodes.
    fast_ppo = ["env_kwargs.episode_length_s=0.3", "n_steps=64", "batch_size=32", "n_epochs=2",
                "policy_kwargs.net_arch=[16, 16]"]

    class Stop(Exception):
        pass

    save = ckpt.save

    def save_then_stop(*a, **k):
        save(*a, **k)
        raise Stop

    monkeypatch.setattr(ckpt, "save", save_then_stop)
    with pytest.raises(Stop):
        _train(tmp_path / "run", steps=512, algo="ppo", overrides=fast_ppo)
    monkeypatch.setattr(ckpt, "save", save)
    path, manifest = ckpt.latest(tmp_path / "run" / "checkpoints")
    assert manifest["exact"] is False and "replay_buffer.pkl" not in manifest["files"]
    _train(tmp_path / "run", steps=512, algo="ppo", overrides=fast_ppo, resume=True)
    from stable_baselines3 import PPO

    assert PPO.load(str(tmp_path / "run" / "model.zip")).num_timesteps == 512
