"""The reproduction report's numbers are the stored results', and those are this code's.

docs/reproduction_results.json (default plant) and docs/reproduction_results_as_printed.json
are results.json of ``fara-gym reproduce`` (regenerate: see docs/reproduction.md). Two checks
keep the report from drifting again:
1. a fresh 2 s reproduction (the shortest reproduce allows) gives exactly the stored
   transient RMSE of A1–A4 (the
   simulation is deterministic, and the 0–1.5 s metric of a 2 s run uses the same
   samples as that of a 30 s run), so the stored file is this code's output;
2. every number the report's text quotes is recomputed from the stored file and must
   appear in the report as written, and every table row of the stored results must be in
   the report verbatim.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fara_gym.experiments.report import tables_markdown
from fara_gym.experiments.reproduce import reproduce
from fara_gym.plants import DEFAULT_PLANT

DOCS = Path(__file__).resolve().parents[2] / "docs"
STORED = {DEFAULT_PLANT: DOCS / "reproduction_results.json",
          "as_printed": DOCS / "reproduction_results_as_printed.json"}
REPORT = DOCS / "reproduction.md"
METHODS = ("A1", "A2", "A3", "A4")


def _stored(plant: str) -> dict:
    return json.loads(STORED[plant].read_text())


def _m(res: dict, name: str, key: str) -> np.ndarray:
    return np.asarray(res["example2"]["methods"][name][key])


@pytest.mark.parametrize("plant", sorted(STORED))
def test_stored_results_are_this_codes_output(tmp_path, plant):
    from fara_gym import kernels

    if kernels.backend() != "numba":
        # The stored results were made on the numba backend; the numpy reference of the env
        # step rounds differently (|Δe| < 1e-14 rad, tests/fara_gym/test_kernels.py; the two
        # backends have their own recorded references in tests/data), so bit equality with
        # the stored numbers is defined on numba only.
        pytest.skip("docs/reproduction_results*.json were made on the numba backend (the fast extra)")
    stored = _stored(plant)
    assert stored["config"]["plant"] == plant
    fresh = reproduce(tmp_path, duration_s=2.0, experiments=("example2",), jobs=1,
                      figures=False, plant=plant)
    assert fresh["config"]["plant"] == plant
    for m in METHODS:
        assert np.array_equal(_m(fresh, m, "rmse_transient"), _m(stored, m, "rmse_transient")), m


def quoted_numbers(res: dict) -> dict[str, str]:
    """Every number the report's text quotes, formatted as the text writes it."""
    ss = {m: _m(res, m, "rmse_steady") for m in METHODS}
    tr = {m: _m(res, m, "rmse_transient") for m in METHODS}
    ch = {m: _m(res, m, "chattering") for m in METHODS}
    others = np.min([ss[m] for m in METHODS[:3]], axis=0)
    ratio = others / ss["A4"]
    obs = res["example1"]["observers"]
    out = {
        "A4 steady": ", ".join(f"{x:.2g}" for x in ss["A4"]),
        "A4 lowest by": "/".join(f"{x:.0f}" for x in ratio),
        "A1/A2 chatter over A4": f"{np.min(np.minimum(ch['A1'], ch['A2']) / ch['A4']):.0f}×",
        "transient ratio A4": ", ".join(f"{x:.2f}" for x in tr["A4"] / np.array([5.55e-2, 1.08e-1, 4.34e-2])),
        "observer3 settling": ", ".join(f"{x:.2f}" for x in obs["observer3"]["settling_time_s"]),
        "observer1 settling": ", ".join(f"{x:.2f}" for x in obs["observer1"]["settling_time_s"]),
        "observer2 settling": ", ".join(f"{x:.2f}" for x in obs["observer2"]["settling_time_s"]),
        "A4 below A1 in the transient": ", ".join(
            f"{x:.1g}%" for x in 100 * (1 - tr["A4"] / tr["A1"])[:2]) + f" and {100 * (1 - tr['A4'][2] / tr['A1'][2]):.1g}%",
        "A3 steady": ", ".join(f"{x:.2g}" for x in ss["A3"]),
        "A1 transient ratio": ", ".join(f"{x:.1f}" for x in tr["A1"] / np.array([5.56e-2, 1.07e-1, 4.12e-2])),
        "A2 transient ratio": ", ".join(f"{x:.1f}" for x in tr["A2"] / np.array([6.72e-2, 1.29e-1, 4.59e-2])),
        "A4 J2 over paper": f"{ss['A4'][1] / 9.5e-8:.1f}×",
        "A3_paper J3 steady": f"{res['variants']['A3_paper']['rmse_steady'][2]:.1g} rad",
        "A3_paper J3 chattering": f"{res['variants']['A3_paper']['chattering'][2]:.2g} N·m",
        "observer RMS after 1 s": "{:.3f}–{:.3f}".format(
            min(min(o["rms_rest"]) for o in obs.values()), max(max(o["rms_rest"]) for o in obs.values())),
    }
    return out


def test_report_quotes_the_stored_numbers():
    res = _stored(DEFAULT_PLANT)
    text = REPORT.read_text()
    for name, value in quoted_numbers(res).items():
        assert value in text, f"{name}: the report should say {value!r}"


def test_report_claims_hold_on_the_stored_results():
    # The "holds?" column of the report's claims table, recomputed.
    res = _stored(DEFAULT_PLANT)
    ss = np.array([_m(res, m, "rmse_steady") for m in METHODS])
    ch = np.array([_m(res, m, "chattering") for m in METHODS])
    tr = np.array([_m(res, m, "rmse_transient") for m in METHODS])
    obs = res["example1"]["observers"]
    # ≤ 1e-6 rad: joints 1 and 2 yes, joint 3 no (the report says 1.4× over)
    assert np.all(ss[3, :2] <= 1e-6) and ss[3, 2] > 1e-6, ss[3]
    assert np.all(ss[3] == ss.min(axis=0))  # A4 the lowest on every joint ...
    ratio = ss[:3].min(axis=0) / ss[3]
    assert np.all((ratio > 10) & (ratio < 100)), ratio  # ... but not by two orders
    assert np.all(np.minimum(ch[0], ch[1]) >= 100 * ch[3])  # A1/A2 chatter ≥ 100× A4
    assert np.all(ch[2] == ch.min(axis=0))  # A3 the smoothest
    assert np.all(ss[2] == ss.max(axis=0))  # A3 the highest steady state on all joints
    assert all(obs["observer3"]["settled"])  # Observer 3 settles on every joint
    t1, t2, t3 = (np.asarray(obs[o]["settling_time_s"]) for o in ("observer1", "observer2", "observer3"))
    assert np.all(t3 < t1) and np.all(t2 < t3)  # 3 beats 1 everywhere, 2 beats 3
    assert np.all(np.sort(tr, axis=0)[:2] == np.sort(tr[[0, 3]], axis=0))  # A1, A4 the two best
    assert np.all(tr[2] == tr.max(axis=0))  # A3 slowest
    assert np.all(tr[3] <= tr[0])  # A4 ≤ A1
    paper_tr = np.array([[5.56e-2, 1.07e-1, 4.12e-2], [6.72e-2, 1.29e-1, 4.59e-2], [5.55e-2, 1.08e-1, 4.34e-2]])
    within = np.abs(np.log(tr[[0, 1, 3]] / paper_tr)) <= np.log(1.3)
    assert np.all(within[:, [0, 2]]) and not np.any(within[:, 1])  # J1, J3 yes; J2 no
    assert not res["variants"]["A3_paper"]["terminated"]


@pytest.mark.parametrize("plant", sorted(STORED))
def test_report_tables_are_the_stored_tables(plant):
    text = REPORT.read_text()
    rows = [line for line in tables_markdown(_stored(plant)).splitlines()
            if line.startswith("| ") and not line.startswith("| method") and not line.startswith("| observer |")]
    missing = [r for r in rows if r not in text]
    assert not missing, missing[:3]
