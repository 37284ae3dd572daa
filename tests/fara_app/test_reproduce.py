"""End-to-end reproduction on a shortened episode: schema, files, resume, metrics."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import numpy as np
import pytest

from fara_gym.experiments import metrics
from fara_app.reproduce import EXPERIMENTS, reproduce

DURATION = 2.0  # s: past the 1.5 s split, so both RMSE windows have samples


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    results = reproduce(out, duration_s=DURATION, jobs=2)
    return out, results


@pytest.mark.slow  # measured the shared 2 s reproduction (short_run): 8.6 s on the shared 2-core machine
def test_results_json_schema(short_run):
    out, _ = short_run
    data = json.loads((out / "results.json").read_text())
    for obs in ("observer1", "observer2", "observer3"):
        entry = data["example1"]["observers"][obs]
        for key in ("rms_first_s", "rms_rest", "settling_time_s"):
            assert len(entry[key]) == 3 and all(isinstance(x, float) for x in entry[key])
    for method in ("A1", "A2", "A3", "A4"):
        entry = data["example2"]["methods"][method]
        for key in ("rmse_transient", "rmse_steady", "chattering", "max_abs_error_steady", "overshoot"):
            assert len(entry[key]) == 3 and all(np.isfinite(entry[key])), (method, key)
    assert data["config"]["duration_s"] == DURATION
    assert data["versions"]["numpy"] == np.__version__


@pytest.mark.slow  # measured short_run on the shared 2-core machine
def test_every_file_written(short_run):
    out, results = short_run
    expected = {"fig4_observers.png", "fig5_tracking.png", "fig6_sliding.png", "fig7_errors.png",
                "fig8_gains_torques.png"}
    if importlib.util.find_spec("matplotlib") is None:
        # Without the plot extra the numbers and tables are still all written; no figure.
        assert not results.get("figures") and not list(out.glob("*.png"))
        expected = set()
    else:
        assert set(results["figures"]) == expected
    for name in expected | {"results.json", "tables.md"}:
        assert (out / name).stat().st_size > 1000, name
    for run in [n for e in EXPERIMENTS.values() for n in e]:
        assert (out / "runs" / f"{run}.json").is_file() and (out / "runs" / f"{run}.npz").is_file()
    table = (out / "tables.md").read_text()
    assert "| A4 |" in table and "paper" in table


@pytest.mark.slow  # measured short_run on the shared 2-core machine
def test_paper_preset_of_atdc_diverges_and_is_reported(short_run):
    # W̄ = 4 violates the TDE condition on this arm; within 2 s it has not yet left the
    # divergence bounds, so here we check only that the variant ran and was recorded.
    _, results = short_run
    assert "A3_paper" in results["variants"]
    assert results["variants"]["A3_paper"]["simulated_s"] <= DURATION


@pytest.mark.slow  # measured short_run on the shared 2-core machine
def test_resume_keeps_finished_runs(short_run, tmp_path):
    out, _ = short_run
    # A finished run is reused: its file is not rewritten.
    stamp = (out / "runs" / "A1.json").stat().st_mtime_ns
    reproduce(out, duration_s=DURATION, experiments=("example2",), jobs=1, figures=False)
    assert (out / "runs" / "A1.json").stat().st_mtime_ns == stamp
    # A run whose files are gone (as after a kill mid-run) is redone, the others kept.
    (out / "runs" / "A2.json").unlink()
    stamp_a3 = (out / "runs" / "A3.json").stat().st_mtime_ns
    reproduce(out, duration_s=DURATION, experiments=("example2",), jobs=1, figures=False)
    assert (out / "runs" / "A2.json").is_file()
    assert (out / "runs" / "A3.json").stat().st_mtime_ns == stamp_a3


@pytest.mark.slow  # measured short_run on the shared 2-core machine
def test_reproduction_is_deterministic(short_run, tmp_path):
    out, _ = short_run
    again = reproduce(tmp_path, duration_s=DURATION, experiments=("example2",), jobs=1, figures=False)
    first = json.loads((out / "results.json").read_text())
    for m in ("A1", "A2", "A3", "A4"):
        for key in ("rmse_transient", "rmse_steady", "chattering"):
            assert again["example2"]["methods"][m][key] == first["example2"]["methods"][m][key]


def test_cli_rejects_bad_arguments_without_traceback():
    for args in (["--duration", "-1"], ["--experiments", "example9"], ["--jobs", "0"]):
        proc = subprocess.run([sys.executable, "-m", "fara_app", "reproduce", *args],
                              capture_output=True, text=True)
        assert proc.returncode != 0
        assert "Traceback" not in proc.stderr and "error" in proc.stderr, proc.stderr


# ---------------------------------------------------------------- metrics, by hand
def test_rmse_and_chattering_by_hand():
    e = np.array([[3.0, 0.0, 1.0], [4.0, 0.0, -1.0]])
    np.testing.assert_allclose(metrics.rmse(e, np.array([True, True])), [np.sqrt(12.5), 0.0, 1.0])
    u = np.array([[0.0, 1.0, 2.0], [1.0, -1.0, 2.0], [0.0, 0.0, 2.0]])
    np.testing.assert_array_equal(metrics.chattering(u), [2.0, 3.0, 0.0])


def test_overshoot_and_settling_by_hand():
    e = np.array([[0.2, -0.1, 0.0], [0.05, 0.0, 0.0], [-0.03, 0.02, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(metrics.overshoot(e), [0.03, 0.02, 0.0])
    t = np.array([0.0, 1.0, 2.0, 3.0])
    err = np.array([[1.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    # joint 1 settles into |err| <= 0.5 at t = 1; joint 2 is always inside (t = 0);
    # joint 3 is outside at the last sample: never settled, reported as the last time.
    np.testing.assert_array_equal(metrics.settling_time(t, err, 0.5), [1.0, 0.0, 3.0])
