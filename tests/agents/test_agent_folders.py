"""The agent commands' output folders: one run per folder (train's final save and
evaluate's files published together), one writer per folder (a lock taken before any
work), every OS error one line, obstacles found before any episode, and the bad inputs of
an agent's ``predict`` and of a hyperparameter file."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents import evaluate as evaluate_module  # noqa: E402
from agents.evaluate import evaluate  # noqa: E402
from agents.policy import AgentPolicy  # noqa: E402
from agents.train import final_mismatch, train  # noqa: E402
from fara_app.cli import main  # noqa: E402
from fara_gym.experiments.io import folder_lock, sha256  # noqa: E402

FAST = ["env_kwargs.episode_length_s=0.3", "learning_starts=50", "policy_kwargs.net_arch=[16, 16]"]
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _train(out, steps=100, **kw):
    args = {"mode": "residual", "algo": "sac", "timesteps": steps, "seed": 0, "out": out,
            "scenario": "paper", "overrides": FAST, "eval_freq": 10_000, "checkpoint_freq": 50,
            "progress_bar": False, **kw}
    return train(**args)


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def _temporaries(root: Path) -> list[str]:
    return sorted(n for n in _tree(root) if ".tmp" in n or ".publish" in n or ".probe" in n)


@pytest.fixture(scope="module")
def agent(tmp_path_factory):
    return _train(tmp_path_factory.mktemp("agents") / "agent")


# ---------------------------------------------------------------- one run per folder
def test_the_final_save_is_published_with_config_naming_its_files(agent):
    config = json.loads((agent / "config.json").read_text())
    assert set(config["files"]) == {"model.zip", "vecnormalize.pkl"}
    for name, digest in config["files"].items():
        assert sha256((agent / name).read_bytes()) == digest
    assert config["trained_timesteps"] == 100 and final_mismatch(agent, config) == []


def test_an_interrupted_final_save_leaves_no_half_run_and_resume_completes_it(tmp_path, monkeypatch):
    # An exception stands in for a kill between the model and its statistics: nothing of
    # the final save is published, and --resume continues from the newest checkpoint.
    from stable_baselines3.common.vec_env import VecNormalize

    class Stop(Exception):
        pass

    save = VecNormalize.save

    def stop_in_final_save(self, path):
        if "checkpoints" not in str(path):
            raise Stop
        return save(self, path)

    monkeypatch.setattr(VecNormalize, "save", stop_in_final_save)
    with pytest.raises(Stop):
        _train(tmp_path / "run", steps=100)
    monkeypatch.setattr(VecNormalize, "save", save)
    out = tmp_path / "run"
    assert not (out / "model.zip").exists() and not (out / "vecnormalize.pkl").exists()
    assert _temporaries(out) == []
    assert _train(out, steps=100, resume=True) == out
    config = json.loads((out / "config.json").read_text())
    assert config["trained_timesteps"] == 100 and final_mismatch(out, config) == []
    AgentPolicy(out)  # loads: model and statistics of one save


def test_a_folder_with_files_of_two_saves_is_refused_by_evaluate_and_repaired_by_resume(agent, tmp_path):
    import shutil

    out = tmp_path / "mixed"
    shutil.copytree(agent, out)
    (out / "vecnormalize.pkl").write_bytes((out / "vecnormalize.pkl").read_bytes() + b"")
    other = tmp_path / "other"
    _train(other, steps=60)
    shutil.copy(other / "model.zip", out / "model.zip")  # a 60-step model beside 100-step statistics
    with pytest.raises(ValueError, match="model.zip differ"):
        AgentPolicy(out)
    # --resume does not take the mixed final save as finished: it continues from the
    # newest checkpoint (at 100 steps, the run's total) and publishes a consistent one.
    _train(out, steps=100, resume=True)
    config = json.loads((out / "config.json").read_text())
    assert final_mismatch(out, config) == [] and config["trained_timesteps"] == 100


def test_an_interrupted_evaluation_leaves_the_previous_one_whole(tmp_path, monkeypatch):
    out = tmp_path / "ev"
    evaluate("paper", ["A3"], [], episodes=1, out=out, duration_s=0.05, progress=False)
    before = {n: (out / n).read_bytes() for n in ("evaluation.md", "evaluation.json", "evaluation.png")}

    class Stop(Exception):
        pass

    def stop(*a, **k):
        raise Stop

    monkeypatch.setattr(evaluate_module, "_plot", stop)  # a kill while drawing A1's figure
    with pytest.raises(Stop):
        evaluate("paper", ["A1"], [], episodes=1, out=out, duration_s=0.05, progress=False)
    assert {n: (out / n).read_bytes() for n in before} == before
    assert _temporaries(out) == []
    data = json.loads(before["evaluation.json"])
    assert list(data["candidates"]) == ["A3"]
    assert data["files"]["evaluation.md"] == sha256(before["evaluation.md"])
    assert data["files"]["evaluation.png"] == sha256(before["evaluation.png"])


_KILL_IN_PUBLISH = r"""
import os, signal, sys
import fara_gym.experiments.io as io
replace = io.os.replace
calls = []
def kill_after_first(src, dst):
    replace(src, dst)
    if ".publish-ready" in str(src):
        calls.append(dst)
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGKILL)
io.os.replace = kill_after_first
from agents.evaluate import evaluate
evaluate("paper", ["A1"], [], episodes=1, out=sys.argv[1], duration_s=0.05, progress=False)
"""


def test_a_kill_inside_the_publish_is_completed_by_the_next_writer(tmp_path):
    out = tmp_path / "ev"
    evaluate("paper", ["A3"], [], episodes=1, out=out, duration_s=0.05, progress=False)
    proc = subprocess.run([sys.executable, "-c", _KILL_IN_PUBLISH, str(out)], capture_output=True, text=True)
    assert proc.returncode == -9, proc.stderr[-2000:]
    assert (out / ".publish-ready").is_dir()  # committed, one file moved: A1's table beside A3's json
    from fara_gym.experiments.io import recover

    with folder_lock(out, "test"):
        recover(out)
    data = json.loads((out / "evaluation.json").read_text())
    assert list(data["candidates"]) == ["A1"]
    for name, digest in data["files"].items():
        assert sha256((out / name).read_bytes()) == digest
    assert not (out / ".publish-ready").exists()


# ---------------------------------------------------------------- one writer per folder
def _no_episode(*a, **k):
    raise AssertionError("an episode was simulated")


@pytest.mark.parametrize("command", ["train", "evaluate", "suite"])
def test_a_second_writer_is_refused_before_any_work(command, tmp_path, capsys, monkeypatch):
    out = tmp_path / "busy"
    out.mkdir()
    live = [out / ".publish.abc.tmp", out / ".config.json.xyz.tmp", out / ".tmp_model.zip"]
    live[0].mkdir()
    for p in live[1:]:
        p.write_bytes(b"a live writer's")
    monkeypatch.setattr(evaluate_module, "run_episode", _no_episode)
    import agents.suite_eval

    monkeypatch.setattr(agents.suite_eval, "run_episode", _no_episode)
    monkeypatch.setattr("agents.train._train_locked", _no_episode, raising=False)
    argv = {"train": ["train", "--out", str(out), "--timesteps", "100", "--no-progress"],
            "evaluate": ["evaluate", "--controllers", "A4", "--duration", "0.05", "--out", str(out)],
            "suite": ["evaluate", "--suite", "test", "--duration", "2", "--out", str(out)]}[command]
    with folder_lock(out, "training run"):  # another process's lock, as far as flock goes
        before = _tree(out)
        code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "in use by another" in err[0], err
    assert _tree(out) == before  # the live writer's temporaries untouched


# ---------------------------------------------------------------- OS errors, obstacles
@pytest.mark.parametrize("command", ["train", "evaluate", "suite"])
def test_an_os_error_without_a_file_name_is_one_line(command, tmp_path, capsys, monkeypatch):
    def full(*a, **k):
        raise OSError(28, "No space left on device")  # no filename, as a library raises it

    monkeypatch.setattr("fara_gym.experiments.io.staged", full, raising=False)
    out = tmp_path / "out"
    argv = {"train": ["train", "--out", str(out), "--timesteps", "60", "--no-progress",
                      *sum((["--set", s] for s in FAST), [])],
            "evaluate": ["evaluate", "--controllers", "A4", "--duration", "0.05", "--out", str(out)],
            "suite": ["evaluate", "--suite", "test", "--duration", "2", "--out", str(out)]}[command]
    if command != "train":
        monkeypatch.setattr(evaluate_module, "_run_all", lambda *a, **k: full(), raising=False)
        import agents.suite_eval

        monkeypatch.setattr(agents.suite_eval, "run_suite", lambda *a, **k: full())
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert str(out) in err[0] and "No space left on device" in err[0] and "Traceback" not in err[0]
    assert not out.exists() or _temporaries(out) == []


@pytest.mark.parametrize("case, make, argv", [
    ("evaluation.json is a folder", lambda o: (o / "evaluation.json").mkdir(parents=True),
     ["evaluate", "--controllers", "A4", "--duration", "0.05"]),
    ("evaluation.png is a folder", lambda o: (o / "evaluation.png").mkdir(parents=True),
     ["evaluate", "--controllers", "A4", "--duration", "0.05"]),
    ("videos is a file", lambda o: (o.mkdir(), (o / "videos").write_text("x")),
     ["evaluate", "--controllers", "A4", "--duration", "0.05", "--video"]),
    ("suite json is a folder", lambda o: (o / "evaluation.json").mkdir(parents=True),
     ["evaluate", "--suite", "test", "--duration", "2"]),
    ("checkpoints is a file", lambda o: (o.mkdir(), (o / "checkpoints").write_text("x")),
     ["train", "--timesteps", "60", "--no-progress"]),
    ("model.zip is a folder", lambda o: (o / "model.zip").mkdir(parents=True),
     ["train", "--timesteps", "60", "--no-progress", "--resume"]),
])
def test_an_obstacle_in_the_folder_is_found_before_any_work(case, make, argv, tmp_path, capsys,
                                                           monkeypatch):
    out = tmp_path / "out"
    make(out)
    monkeypatch.setattr(evaluate_module, "run_episode", _no_episode)
    import agents.suite_eval

    monkeypatch.setattr(agents.suite_eval, "run_episode", _no_episode)
    monkeypatch.setattr("agents.train._train_locked", _no_episode, raising=False)
    before = _tree(out)
    code = main([*argv, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "Traceback" not in err[0], err
    assert "remove it or choose another --out" in err[0]
    assert _tree(out) == before


# ---------------------------------------------------------------- edge inputs
@pytest.mark.parametrize("bad, match", [
    (lambda w: "abc", r"observation must be a real array of shape \({w},\) or \(n_envs, {w}\), got str"),
    (lambda w: {"q": 1}, r"observation must be a real array of shape \({w},\) or \(n_envs, {w}\), got dict"),
    (lambda w: np.full(w, np.nan), "observation contains NaN or inf"),
    (lambda w: np.zeros(w + 2), r"shape \({w},\) or \(n_envs, {w}\), got shape \({w2},\)"),
    (lambda w: np.zeros(w, dtype=complex), "dtype complex128"),
], ids=["str", "dict", "nan", "wrong length", "complex"])
def test_agent_predict_refuses_what_is_not_an_observation(bad, match, agent):
    policy = AgentPolicy(agent)
    w = policy.model.observation_space.shape[-1]  # the agent's features (18: no clock)
    with pytest.raises(ValueError, match=match.format(w=w, w2=w + 2)):
        policy.predict(bad(w))
    policy.predict(np.zeros(w))  # the expected shape works


@pytest.mark.parametrize("content", [bytes(range(256)) * 4, b"\x89PNG\r\n\x1a\n\x00\x00",
                                     b"a:\n\tb: 1\n", b"- [unclosed\n"])
def test_a_binary_or_non_yaml_hyperparameter_file_is_one_line(content, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("hp.yml").write_bytes(content)
    code = main(["train", "--out", "run", "--hyperparams", "hp.yml", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "hp.yml" in err[0] and "Traceback" not in err[0], err
    assert not Path("run").exists()


HUGE = str(10**400)


@pytest.mark.parametrize("argv, field", [
    (["train", "--timesteps", HUGE], "--timesteps"),
    (["train", "--eval-freq", HUGE], "--eval-freq"),
    (["train", "--checkpoint-freq", HUGE], "--checkpoint-freq"),
    (["train", "--seed", HUGE], "--seed"),
    (["train", "--set", f"n_timesteps={HUGE}"], "n_timesteps"),
    (["train", "--set", f"learning_rate={HUGE}"], "learning_rate"),
    (["train", "--set", f"buffer_size={HUGE}"], "buffer_size"),
    (["train", "--set", f"env_kwargs.action_repeat={HUGE}"], "action_repeat"),
    (["train", "--set", f"env_kwargs.scale={HUGE}"], "scale"),
    (["train", "--set", f"env_kwargs.disturbance_scale={HUGE}"], "disturbance_scale"),
    (["evaluate", "--controllers", "A4", "--episodes", HUGE], "--episodes"),
    (["evaluate", "--controllers", "A4", "--env-kwargs", f"w_rate={HUGE}"], "w_rate"),
], ids=lambda x: x if isinstance(x, str) else None)
def test_a_huge_integer_anywhere_on_the_command_line_is_one_line(argv, field, tmp_path, capsys):
    out = tmp_path / "out"
    code = main([*argv, "--out", str(out), *(["--no-progress"] if argv[0] == "train" else [])])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and field in err[0] and "Traceback" not in err[0], err
    assert "Overflow" not in err[0] and not out.exists()
