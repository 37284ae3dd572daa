"""The RL study's scripts: the relative summary table and the coupling replay."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _cand(transient, steady):
    return {"rmse_transient": {"mean": transient}, "rmse_steady": {"mean": steady}, "terminated": 0}


def test_relative_table_is_per_seed_ratio_to_the_baseline():
    summary = _load("rl_summary")
    data = {"scenario": "paper", "candidates": {
        "A4": _cand([1.0, 2.0, 4.0], [1.0, 1.0, 1.0]),
        "res_0": _cand([1.25, 2.0, 2.0], [1.0, 1.0, 1.0]),  # binary-exact ratios
        "res_1": _cand([0.75, 2.5, 40.0], [1.0, 1.0, float("nan")]),
    }}
    row = next(line for line in summary.relative(data).splitlines() if line.startswith("| res |"))
    cells = [c.strip() for c in row.strip("|").split("|")][1:]
    # J1: +25% and −25% → mean 0; J2: 0 and +25%; J3: −50% and ×10 → mean +425% = ×5.25;
    # steady J3: one seed NaN (window empty) is left out, not averaged in.
    assert cells[0] == "+0% [-25%, +25%]"
    assert cells[1] == "+12.5% [+0%, +25%]"
    assert cells[2] == "×5.25 [-50%, ×10]"
    assert cells[5] == "+0%"
    assert summary.relative({"scenario": "paper", "candidates": {"res_0": data["candidates"]["res_0"]}}) == ""


@pytest.mark.slow  # measured 6.7 s on the shared 2-core machine
def test_coupling_replay_of_the_agents_own_space_matches_evaluate(tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    from agents.evaluate import evaluate

    # Trained in decoupled space; its residual is 0 before 1.5 s and below 5e-3 rad, so the
    # replay runs the payload episode of its own plant (as printed) to 3 s, where joint 3 is
    # off by more than that.
    folder = ROOT / "agents" / "pretrained" / "residual_sac"
    monkeypatch.setattr(sys, "argv", ["rl_coupling", str(folder), "--scenario", "payload", "--plant", "as_printed",
                                      "--duration", "3.0", "--out", str(tmp_path)])
    _load("rl_coupling").main()
    rows = json.loads((tmp_path / "coupling.json").read_text())["rows"]
    assert len(rows) == 6 and (tmp_path / "coupling.md").is_file()
    own = next(r for r in rows if r["space"] == "decoupled" and r["mask"] == "all")
    res = evaluate("payload", [], [str(folder)], episodes=1, out=tmp_path / "eval", duration_s=3.0,
                   progress=False, plant="as_printed")
    # Unmasked, in the space it was trained in, the replay is the agent itself: same code
    # path, same floats.
    np.testing.assert_array_equal(own["rmse_steady"], res["candidates"]["residual_sac"]["rmse_steady"]["mean"])
    torque_j3 = next(r for r in rows if r["space"] == "torque" and r["mask"] == "J3 only")
    assert torque_j3["rmse_steady"] != own["rmse_steady"]


def test_gate_floor_and_replay_scripts_refuse_bad_input_before_any_work(tmp_path, capsys):
    # Exit 2 with one line naming the value, and nothing written.
    assert _load("rl_gate_floor").main(["--duration", "1.0", "--out", str(tmp_path / "g")]) == 2
    assert "--duration must be > 1.5 s" in capsys.readouterr().err
    assert not (tmp_path / "g").exists()


def test_replay_script_refuses_bad_input_before_any_work(tmp_path, capsys):
    pytest.importorskip("yaml")  # the replay loads an agent's stack (agents.train: the 'rl' extra)
    replay = _load("rl_gate_replay")
    assert replay.main(["some_agent", "--variant", "x={not json", "--out", str(tmp_path / "r")]) == 2
    assert replay.main(["some_agent", "--suite", "nope", "--out", str(tmp_path / "r")]) == 2
    assert "unknown suite 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
