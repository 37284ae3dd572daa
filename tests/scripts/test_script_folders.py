"""The scripts that write results write their --out as the commands do: locked before
any work (a second writer is one line, exit 2), obstacles found first, files published
together, any OS error one line."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from fara_gym.experiments.io import folder_lock, script_main  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"_folders_{name}", ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _no_run(*a, **k):
    raise AssertionError("an episode was simulated")


SCRIPTS = [("rl_gate_floor", [], "gate_floor.json"),
           ("rl_harm_floor", ["--suite", "test"], "harm_floor.json"),
           ("rl_gate_replay", [str(ROOT / "agents" / "pretrained" / "residual_sac")], "replay.json")]


@pytest.mark.parametrize("name, argv, output", SCRIPTS, ids=[s[0] for s in SCRIPTS])
def test_a_script_refuses_a_second_writer_and_an_obstacle_before_any_episode(name, argv, output,
                                                                              tmp_path, capsys, monkeypatch):
    module = _load(name)
    monkeypatch.setattr(module, "run_suite", _no_run)
    out = tmp_path / "out"
    with folder_lock(out, "study"):
        code = script_main(name, lambda: module.main([*argv, "--out", str(out)]))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "in use by another" in err[0], err
    (out / output).mkdir(parents=True)
    code = script_main(name, lambda: module.main([*argv, "--out", str(out)]))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "is a folder" in err[0], err


def test_an_os_error_without_a_file_name_names_the_folder(tmp_path, capsys, monkeypatch):
    module = _load("rl_gate_floor")

    def full(*a, **k):
        raise OSError(28, "No space left on device")  # as a library raises it: no file name

    monkeypatch.setattr(module, "run_suite", full)
    out = tmp_path / "out"
    assert script_main("rl_gate_floor", lambda: module.main(["--out", str(out)])) == 2
    assert capsys.readouterr().err.strip() == f"rl_gate_floor: error: {out}: No space left on device"
    assert not out.exists()
