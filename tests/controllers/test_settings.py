"""Every documented setting works: ``NUMBA_DISABLE_JIT=1`` (numba's debugging switch) and
``FARA_GYM_BACKEND=numpy`` run every controller, the vector env and the residual env;
``FARA_GYM_CACHE_DIR`` pointing nowhere writable costs a warning, not the run;
``FARA_GYM_DEBUG=1`` shows the traceback the CLI otherwise folds into one line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fara_gym.kernels import HAVE_NUMBA

PROBE = Path(__file__).with_name("settings_probe.py")


def _probe(**env: str) -> dict:
    proc = subprocess.run([sys.executable, str(PROBE)], capture_output=True, text=True,
                          env={**os.environ, **env}, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def default():
    return _probe()


# The same law functions in every case: run uncompiled (NUMBA_DISABLE_JIT) or as the numpy
# reference (FARA_GYM_BACKEND=numpy), they differ from the compiled run only in the order
# of a few floating-point operations (measured: 0 and 3e-14 rad after 60 steps); 1e-11
# leaves a margin of ~300 over that, and a wrong law or parameter would be off by > 1e-6.
@pytest.mark.parametrize("setting", [{"NUMBA_DISABLE_JIT": "1"}, {"FARA_GYM_BACKEND": "numpy"},
                                     pytest.param({"NUMBA_DISABLE_JIT": "1", "FARA_GYM_BACKEND": "numba"},
                                                  marks=pytest.mark.skipif(not HAVE_NUMBA, reason=(
                                                      "FARA_GYM_BACKEND=numba needs numba")))],
                         ids=["NUMBA_DISABLE_JIT=1", "FARA_GYM_BACKEND=numpy", "both"])
def test_every_controller_runs_under_each_setting(setting, default):
    got = _probe(**setting)
    assert set(got) == set(default) and {"A1", "A2", "A3", "A4", "CT", "SMC", "vector A4"} <= set(got)
    for name in default:
        np.testing.assert_allclose(got[name], default[name], rtol=0, atol=1e-11, err_msg=name)


@pytest.mark.slow  # every kernel compiled afresh, uncached (~40 s)
def test_an_unwritable_cache_folder_costs_a_warning_not_the_run(default, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder would go")
    got = _probe(FARA_GYM_CACHE_DIR=str(blocker / "cache"))
    for name in default:
        np.testing.assert_allclose(got[name], default[name], rtol=0, atol=1e-11, err_msg=name)


def test_fara_gym_debug_shows_the_traceback(tmp_path):
    argv = [sys.executable, "-m", "fara_app", "evaluate", "--controllers", "A4", "--duration", "0.05",
            "--out", str(tmp_path / "ev")]
    (tmp_path / "ev").mkdir()
    (tmp_path / "ev" / "evaluation.json").mkdir()  # an obstacle: a ValueError before any work
    plain = subprocess.run(argv, capture_output=True, text=True)
    debug = subprocess.run(argv, capture_output=True, text=True, env={**os.environ, "FARA_GYM_DEBUG": "1"})
    assert plain.returncode == 2 and "Traceback" not in plain.stderr
    assert debug.returncode != 0 and "Traceback" in debug.stderr
