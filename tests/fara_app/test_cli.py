"""The command line refuses before working, in one line, and keeps tracebacks for bugs.

Each refusal is checked three ways: exit status 2, a single ``fara-gym CMD: error: ...``
line on stderr with no traceback, and no file or folder created by the refused command.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from fara_app import cli
from fara_app.cli import main


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def _refused(argv, capsys, root: Path, match: str) -> None:
    before = _tree(root)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"fara-gym {argv[0]}: error: "), err
    assert match in err[0], err
    assert _tree(root) == before, "a refused command left files behind"


UNWRITABLE = ["/proc/fara-gym-out", "/proc/self/fara-gym-out/deeper", "/sys/fara-gym-out"]


@pytest.mark.parametrize("out", UNWRITABLE)
@pytest.mark.parametrize("command", ["reproduce", "evaluate", "bench"])
def test_unwritable_out_is_refused_before_any_work(command, out, capsys, tmp_path, monkeypatch):
    # /proc and /sys take no new files even as root (unlike a chmod'ed folder). Any work
    # started would be visible as a call into the command's module: none may happen.
    if not Path("/proc/self").exists():
        pytest.skip("no /proc on this platform")
    monkeypatch.setattr(cli, "_run", lambda args: pytest.fail("work started before the check"))
    monkeypatch.chdir(tmp_path)
    extra = ["--controllers", "A4"] if command == "evaluate" else []
    _refused([command, "--out", out, *extra], capsys, tmp_path, "not writable")


@pytest.mark.parametrize("command", ["reproduce", "evaluate", "bench", "train"])
def test_out_that_is_a_file_is_refused(command, capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(cli, "_run", lambda args: pytest.fail("work started before the check"))
    target = tmp_path / "a_file"
    target.write_text("keep me")
    for out in (target, target / "inside"):
        _refused([command, "--out", str(out)], capsys, tmp_path, "is a file")
    assert target.read_text() == "keep me"


@pytest.mark.parametrize("out", ["", "   "])
def test_empty_out_is_refused(out, capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(cli, "_run", lambda args: pytest.fail("work started before the check"))
    monkeypatch.chdir(tmp_path)
    _refused(["reproduce", "--out", out], capsys, tmp_path, "must be a folder path")


def test_writable_missing_out_passes_the_check_without_being_created(tmp_path):
    target = tmp_path / "new" / "deeper"
    cli.check_output_dir("--out", str(target))
    assert not (tmp_path / "new").exists() and _tree(tmp_path) == set()


def test_missing_inputs_are_refused(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(cli, "_run", lambda args: pytest.fail("work started before the check"))
    monkeypatch.chdir(tmp_path)
    _refused(["evaluate", "--agent", str(tmp_path / "nope"), "--out", "ev"], capsys, tmp_path,
             "is not an existing folder")
    pytest.importorskip("stable_baselines3")
    _refused(["train", "--out", "tr", "--hyperparams", "missing.yml"], capsys, tmp_path,
             "is not an existing file")


@pytest.mark.parametrize("module", ["stable_baselines3", "torch", "yaml"])
def test_missing_rl_extra_names_the_extra(module, capsys, tmp_path, monkeypatch):
    # sys.modules[name] = None is how Python spells "not importable": find_spec and
    # import both report it missing, as on an install without the extra.
    monkeypatch.setitem(sys.modules, module, None)
    monkeypatch.setattr(cli, "_run", lambda args: pytest.fail("work started before the check"))
    monkeypatch.chdir(tmp_path)
    (tmp_path / "agent").mkdir()
    for argv in (["train", "--out", "tr"], ["evaluate", "--agent", "agent", "--out", "ev"]):
        _refused(argv, capsys, tmp_path, "pip install 'fara-gym[rl]'")


def test_env_kwargs_without_yaml_are_refused_before_work(capsys, tmp_path, monkeypatch):
    # --env-kwargs values are YAML: on an install without it the check names the extra
    # before anything runs, for controllers alone as for agents.
    monkeypatch.setitem(sys.modules, "yaml", None)
    monkeypatch.setattr(cli, "_run", lambda args: pytest.fail("work started before the check"))
    monkeypatch.chdir(tmp_path)
    _refused(["evaluate", "--controllers", "A4", "--env-kwargs", "payload_mass=5", "--out", "ev"],
             capsys, tmp_path, "pip install 'fara-gym[rl]'")


def test_evaluate_of_controllers_needs_no_extra(capsys, tmp_path, monkeypatch):
    # A core install evaluates the controllers: no YAML, SB3 or torch on the way (the
    # --env-kwargs parser once imported yaml even with no --env-kwargs given).
    for module in ("yaml", "stable_baselines3", "torch"):
        monkeypatch.setitem(sys.modules, module, None)
    out = tmp_path / "ev"
    assert main(["evaluate", "--controllers", "A4", "--duration", "0.05", "--out", str(out)]) == 0
    assert (out / "evaluation.json").is_file()


def test_missing_extra_found_during_work_is_one_line_too(capsys, tmp_path, monkeypatch):
    def run(args):
        raise ModuleNotFoundError("No module named 'matplotlib'", name="matplotlib")

    monkeypatch.setattr(cli, "_run", run)
    monkeypatch.chdir(tmp_path)
    _refused(["reproduce", "--out", "r"], capsys, tmp_path, "pip install 'fara-gym[repro]'")


def test_bugs_keep_their_traceback_and_debug_shows_every_traceback(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)

    def bug(args):
        raise RuntimeError("a bug")

    monkeypatch.setattr(cli, "_run", bug)
    with pytest.raises(RuntimeError, match="a bug"):
        main(["reproduce", "--out", "r"])

    def bad(args):
        raise ValueError("bad value")

    monkeypatch.setattr(cli, "_run", bad)
    with pytest.raises(ValueError, match="bad value"):
        main(["--debug", "reproduce", "--out", "r"])
    monkeypatch.setenv("FARA_GYM_DEBUG", "1")
    with pytest.raises(ValueError, match="bad value"):
        main(["reproduce", "--out", "r"])


def test_refusal_as_a_process_exits_2_with_one_line(tmp_path):
    if not Path("/proc/self").exists():
        pytest.skip("no /proc on this platform")
    env = {k: v for k, v in os.environ.items() if k != "FARA_GYM_DEBUG"}
    proc = subprocess.run([sys.executable, "-m", "fara_app", "reproduce", "--out", "/proc/x"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []
