"""argparse's own refusals (types, choices, missing or unknown flags) follow the CLI's
contract like every other bad input: ONE line on stderr naming the flag, the value and the
valid range, exit status 2, no file created in the working folder or in --out. One message
per flag: the range argparse's type reports is the one the Python API checks."""

from __future__ import annotations

from pathlib import Path

import pytest

from fara_app.cli import main

BAD = {
    "reproduce": [
        (["--duration", "nan"], "--duration must be a finite number in [2, 300]"),
        (["--duration", "inf"], "--duration must be a finite number in [2, 300]"),
        (["--duration", "1"], "--duration must be a finite number in [2, 300]"),
        (["--duration", "abc"], "--duration must be a number in [2, 300]"),
        (["--experiments", "example3"], "unknown experiment"),
        (["--experiments", "example1,example1"], "more than once"),
        (["--seed", "-1"], "--seed must be an integer in [0, 4294967295]"),
        (["--seed", "1.5"], "--seed must be an integer in [0, 4294967295]"),
        (["--seed", str(2**32)], "--seed must be an integer in [0, 4294967295]"),
        (["--jobs", "0"], "--jobs must be an integer in [1, 64]"),
        (["--jobs", "x"], "--jobs must be an integer in [1, 64]"),
        (["--bogus"], "unrecognized arguments: --bogus"),
    ],
    "train": [
        (["--timesteps", "0"], "--timesteps must be an integer in [1, inf)"),
        (["--timesteps", "1e3"], "--timesteps must be an integer"),
        (["--n-envs", "0"], "--n-envs must be an integer in [1, 256]"),
        (["--n-envs", "257"], "--n-envs must be an integer in [1, 256]"),
        (["--eval-freq", "0"], "--eval-freq must be an integer in [1, inf)"),
        (["--checkpoint-freq", "-3"], "--checkpoint-freq must be an integer in [1, inf)"),
        (["--seed", "nan"], "--seed must be an integer in [0, 4294967295]"),
        (["--algo", "dqn"], "--algo: invalid choice"),
        (["--mode", "hybrid"], "--mode: invalid choice"),
    ],
    "evaluate": [
        (["--episodes", "0"], "--episodes must be an integer in [1, 10000]"),
        (["--duration", "0"], "--duration must be a finite number in (0, 100000]"),
        (["--duration=-inf"], "--duration must be a finite number in (0, 100000]"),
        (["--seed", "-2"], "--seed must be an integer in [0, 4294967295]"),
        (["--initial-noise", "nan"], "--initial-noise must be a finite number in [0, 3.14159]"),
        (["--env-kwargs"], "expected at least one argument"),
    ],
    "bench": [
        (["--quick=yes"], "--quick: ignored explicit argument 'yes'"),
        (["--quick", "3"], "unrecognized arguments: 3"),
    ],
}
CASES = [(cmd, flags, match) for cmd, rows in BAD.items() for flags, match in rows]


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.mark.parametrize("cmd, flags, match", CASES,
                         ids=[f"{c} {' '.join(f)}" for c, f, _ in CASES])
def test_every_parser_error_is_one_line_exit_2_and_writes_nothing(cmd, flags, match, tmp_path,
                                                                  capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    argv = [cmd, "--out", str(out), *flags]
    assert main(argv) == 2  # the console script exits with main's return value
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"fara-gym {cmd}: error: "), lines
    assert match in lines[0], lines
    assert "usage:" not in captured.err and "Traceback" not in captured.err
    assert _tree(tmp_path) == set(), "a refused command left files behind"


@pytest.mark.parametrize("argv, match", [
    ([], "the following arguments are required: command"),
    (["moon"], "invalid choice: 'moon'"),
    (["train"], "the following arguments are required: --out"),
])
def test_top_level_and_missing_argument_errors_are_one_line(argv, match, tmp_path, capsys,
                                                            monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and match in lines[0], lines
    assert _tree(tmp_path) == set()


def test_help_and_version_still_exit_0(capsys):
    for argv in (["--help"], ["reproduce", "--help"], ["--version"]):
        assert main(argv) == 0
    assert "usage:" in capsys.readouterr().out
