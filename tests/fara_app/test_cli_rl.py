"""The RL side of the command line: --version, --help text, evaluate --env-kwargs, short
runs, resume from the final model and a resume with nothing to do."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from fara_app.cli import build_parser, main


def test_version():
    from fara_gym import __version__

    out = subprocess.run([sys.executable, "-m", "fara_app", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == f"fara-gym {__version__}"


@pytest.mark.parametrize("argv", [[], ["reproduce"], ["train"], ["evaluate"], ["bench"]])
def test_help_has_no_raw_rst_markup(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args([*argv, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "``" not in text and ":func:" not in text and "usage: fara-gym" in text


def _evaluate(tmp_path, *extra):
    out = tmp_path / "ev"
    rc = main(["evaluate", "--controllers", "A4", "--duration", "0.05", "--out", str(out), *extra])
    return rc, out


@pytest.mark.parametrize("scenario, kwargs, attr, value", [
    ("paper", ["payload_mass=5"], "payload_mass", 5.0),
    ("payload", ["disturbance_scale=0.5", "friction=false"], "disturbance_scale", 0.5),
    ("heavy_mismatch", ["reference=random"], "reference_kind", "random"),
    ("paper", ["initial_position=[0.1, 0.0, 0.0]"], "initial_position", [0.1, 0.0, 0.0]),
])
def test_evaluate_env_kwargs_reach_the_env_in_any_scenario(tmp_path, monkeypatch, scenario, kwargs, attr, value):
    pytest.importorskip("yaml")  # --env-kwargs values are YAML (the 'rl' extra)
    import agents.evaluate as ev
    from fara_gym.env import FaraAT2Env

    import functools

    seen = []
    real = FaraAT2Env.__init__

    @functools.wraps(real)  # keeps the signature that the option check reads
    def spy(self, *a, **k):
        real(self, *a, **k)
        seen.append(self)

    monkeypatch.setattr(FaraAT2Env, "__init__", spy)
    rc, out = _evaluate(tmp_path, "--scenario", scenario, "--env-kwargs", *kwargs)
    assert rc == 0
    results = json.loads((out / "evaluation.json").read_text())
    assert set(results["env_kwargs"]) == {k.split("=")[0] for k in kwargs}
    got = getattr(seen[-1], attr)
    assert (list(got) if isinstance(got, np.ndarray) else got) == value
    assert ev  # the module the CLI calls


@pytest.mark.parametrize("kwargs, match", [
    (["gravity=3"], "unknown env option 'gravity'"),
    (["payload_mass=-1"], "payload_mass"),
    (["episode_length_s=3"], "--duration"),
    (["initial_position_noise=0.1"], "--initial-noise"),
    (["payload_mass"], "key=value"),
    (["reference=moon"], "reference"),
])
def test_evaluate_bad_env_kwargs_exit_2_and_write_nothing(tmp_path, capsys, kwargs, match):
    pytest.importorskip("yaml")  # --env-kwargs values are YAML (the 'rl' extra)
    rc, out = _evaluate(tmp_path, "--env-kwargs", *kwargs)
    assert rc == 2 and not out.exists()
    assert match in capsys.readouterr().err


def test_short_runs_print_a_dash_and_a_note_not_nan(tmp_path, capsys):
    rc, out = _evaluate(tmp_path)  # 0.05 s: the steady-state window (from 1.5 s) is empty
    assert rc == 0
    text = (out / "evaluation.md").read_text()
    assert "nan" not in text.lower() and "–, –, –" in text and "no sample in that window" in text
    assert main(["evaluate", "--controllers", "A4", "--duration", "1.6", "--out", str(tmp_path / "b")]) == 0
    text = (tmp_path / "b" / "evaluation.md").read_text()  # (the header's "0–1.5 s" is a range)
    assert "–," not in text and "no sample" not in text


def test_evaluate_video_writes_one_mp4_per_candidate(tmp_path):
    pytest.importorskip("moviepy")
    pytest.importorskip("stable_baselines3")
    from pathlib import Path

    agent = Path(__file__).resolve().parents[2] / "agents" / "pretrained" / "residual_sac"
    rc, out = _evaluate(tmp_path, "--controllers", "A1,A4", "--agent", str(agent), "--video",
                        "--episodes", "2")
    assert rc == 0
    assert sorted(p.name for p in (out / "videos").iterdir()) == ["A1.mp4", "A4.mp4", "residual_sac.mp4"]


# ---------------------------------------------------------------------- train --resume
FAST = ["env_kwargs.episode_length_s=0.3", "learning_starts=50", "policy_kwargs.net_arch=[16, 16]"]


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_resume_from_the_final_model_when_no_checkpoint_exists(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import SAC

    from agents.train import train

    out = tmp_path / "run"
    # checkpoint_freq > timesteps: the run leaves model.zip and no checkpoint.
    train("residual", "sac", 100, seed=0, out=out, scenario="paper", overrides=FAST,
          eval_freq=1000, checkpoint_freq=1000, progress_bar=False)
    assert not list((out / "checkpoints").glob("*.zip")) if (out / "checkpoints").exists() else True
    train("residual", "sac", 160, seed=0, out=out, scenario="paper", overrides=FAST,
          eval_freq=1000, checkpoint_freq=1000, resume=True, progress_bar=False)
    assert SAC.load(str(out / "model.zip")).num_timesteps == 160
    assert json.loads((out / "config.json").read_text())["trained_timesteps"] == 160

    # Nothing left to do: said so, nothing rewritten (config.json keeps its 160).
    messages = []
    before = (out / "config.json").read_bytes()
    for total in (160, 120):
        assert train("residual", "sac", total, seed=0, out=out, scenario="paper", overrides=FAST,
                     resume=True, progress_bar=False, log=messages.append) is None
    assert (out / "config.json").read_bytes() == before
    assert len(messages) == 2 and all("nothing to train" in m and "160" in m for m in messages)


def test_cli_reports_a_no_op_resume(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "run"
    base = ["train", "--mode", "pure", "--algo", "sac", "--scenario", "paper", "--out", str(out),
            "--timesteps", "60", "--checkpoint-freq", "1000", "--eval-freq", "1000", "--no-progress",
            *sum((["--set", s] for s in FAST), [])]
    assert main(base) == 0
    assert main([*base, "--resume"]) == 0
    text = capsys.readouterr().out
    assert "nothing to train" in text and text.count("wrote") == 1
