"""The identification script's scoring and selection rules, and the registry agreeing with
the stored study (docs/plant_identification/plant_identification.json)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from fara_gym.plants import DEFAULT_PLANT, PLANTS

ROOT = Path(__file__).resolve().parents[2]
STUDY = ROOT / "docs" / "plant_identification" / "plant_identification.json"


@pytest.fixture(scope="module")
def pi():
    spec = importlib.util.spec_from_file_location("plant_identification",
                                                  ROOT / "scripts" / "plant_identification.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_log_error_is_the_rms_of_log_ratios(pi):
    paper = np.array([1.0, 2.0, 4.0])
    assert pi.log_error(paper, paper) == 0.0
    # a factor 2 on every number is ln 2, whichever side
    assert pi.log_error(2 * paper, paper) == pytest.approx(math.log(2), rel=1e-15)
    assert pi.log_error(paper / 2, paper) == pytest.approx(math.log(2), rel=1e-15)
    assert pi.log_error([1.0, 2.0, 16.0], paper) == pytest.approx(math.log(4) / math.sqrt(3), rel=1e-15)
    for bad in ([1.0, np.nan, 4.0], [1.0, 0.0, 4.0], [1.0, -2.0, 4.0]):
        assert pi.log_error(bad, paper) == math.inf  # a diverged run never wins


def test_adopted_reading_stops_at_the_first_tie(pi):
    path = [{"flip": "com3.z", "score": 1.5}, {"flip": "dist3.2", "score": 1.495},
            {"flip": "com2.x", "score": 1.48}]
    assert pi.adopted_reading(("p0.2",), 2.9, path) == ("com3.z", "p0.2")
    assert pi.adopted_reading(("p0.2",), 2.9, path[:1]) == ("com3.z", "p0.2")
    assert pi.adopted_reading(("p0.2",), 1.505, path) == ("p0.2",)  # first step a tie too
    assert pi.adopted_reading((), 2.0, []) == ()


def test_choose_rho_res_takes_the_lowest_error_within_the_chattering_bound(pi):
    paper = pi.PAPER_CH[3]
    rows = [{"rho_res": 1e-3, "rmse_steady": [4e-7, 6e-7, 3e-6], "chattering": list(paper), "terminated": False},
            {"rho_res": 1e-7, "rmse_steady": [2e-7, 2e-7, 5e-7], "chattering": list(1.9 * paper), "terminated": False},
            {"rho_res": 1e-9, "rmse_steady": [1e-7, 1e-7, 1e-7], "chattering": list(2.1 * paper), "terminated": False}]
    assert pi.choose_rho_res(rows) == 1e-7  # 1e-9 is better but chatters > 2x the paper


def test_registry_default_is_the_studys_adopted_reading():
    study = json.loads(STUDY.read_text())
    assert sorted(PLANTS[DEFAULT_PLANT].flips()) == sorted(study["adopted"])
    assert sorted(PLANTS["descent_optimum"].flips()) == sorted(study["chosen"])
    assert PLANTS["as_printed"].flips() == ()
    # the ranking's best transient reading beats the printed one by the margin the report cites
    assert study["ranked"][0]["score"] < study["as_printed_score"] / 2


REPORT = ROOT / "docs" / "plant_identification.md"
SENS = ROOT / "docs" / "plant_identification" / "sensitivity.json"
FULL = ROOT / "docs" / "plant_identification" / "identified_full.json"


def test_report_tables_are_the_stored_studys(pi):
    # The report pastes what the script prints; regenerated from the stored JSON they
    # must be in the report verbatim.
    text = REPORT.read_text()
    for block in (pi.markdown(json.loads(STUDY.read_text())),
                  pi.sensitivity_markdown(json.loads(SENS.read_text()))):
        missing = [line for line in block.splitlines() if line.strip() and line not in text]
        assert not missing, missing[:3]


def test_report_text_quotes_the_stored_numbers(pi):
    study, sens, full = (json.loads(p.read_text()) for p in (STUDY, SENS, FULL))
    text = REPORT.read_text()
    path = study["stage4_path"]
    rows = {r["rho_res"]: r for r in sens["rho_res"]}
    chat = {k: np.max(np.asarray(r["chattering"]) / pi.PAPER_CH[3]) for k, r in rows.items()}
    tied = sorted(r["score"] for r in study["ranked"] if r["score"] <= study["ranked"][0]["score"] + pi.TIE)
    quoted = [
        f"{study['as_printed_score']:.3f}",
        f"{path[0]['score']:.3f}",  # com3.z's step
        f"for {path[0]['score'] - path[1]['score']:.3f}", f"for {path[1]['score'] - path[2]['score']:.3f} more",
        f"{tied[0]:.4f} vs {[s for s in tied if s > tied[0] + 1e-3][0]:.4f}",
        f"{study['stage4_margins']['com3.x']:+.3f} if flipped",
        "**ρ_res = 1e-6**",
        f"≤ {chat[1e-6]:.2f}× the paper's", f"{chat[1e-7]:.2f}× the paper's chattering on joint 2",
        ", ".join(f"{x:.1e}" for x in rows[1e-7]["rmse_steady"]).replace("e-0", "e-"),
        f"{max(full['max_abs_Ddot_after_1s']):.1f} rad/s³",
    ]
    missing = [q for q in quoted if q not in text]
    assert not missing, missing
    assert sens["rho_res_chosen"] == 1e-6  # the config default the README and the docstring cite
    from controllers import AFxTSMCConfig

    assert AFxTSMCConfig().rho_res == sens["rho_res_chosen"]
    assert full["claims"]["observer3_settles"] and full["claims"]["Ddot_within_pi3"]
    assert full["claims"]["D_within_kappa_A1_A2"]
