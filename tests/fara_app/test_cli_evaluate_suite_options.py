"""`fara-gym evaluate --suite`: the options a suite does not use are refused, not ignored,
and its evaluation.json records its plant (README: every evaluation.json does)."""

from __future__ import annotations

import json

import pytest

from fara_app.cli import main


@pytest.mark.parametrize("option", [["--plant", "as_printed"], ["--env-kwargs", "payload_mass=5"],
                                    ["--video"], ["--seed", "3"], ["--initial-noise", "0.1"],
                                    ["--scenario", "payload"], ["--episodes", "4"]])
def test_evaluate_suite_refuses_the_options_a_suite_ignores(tmp_path, capsys, option):
    # A suite fixes every episode's options and seed: these were dropped silently (with
    # --plant as_printed the suite ran on the identified plant, and said nothing).
    out = tmp_path / "out"
    code = main(["evaluate", "--suite", "paper", "--controllers", "A4", "--duration", "2",
                 "--out", str(out), *option])
    err = capsys.readouterr().err
    assert code == 2 and option[0] in err and "--suite" in err, err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_evaluate_suite_records_its_plant(tmp_path):
    from agents.suite_eval import evaluate_suite
    from fara_gym.plants import DEFAULT_PLANT

    evaluate_suite("paper", [], [], tmp_path / "ev", duration_s=2.0, progress=False)
    report = json.loads((tmp_path / "ev" / "evaluation.json").read_text())
    assert report["plant"] == DEFAULT_PLANT
