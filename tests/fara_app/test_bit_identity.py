"""A short ``fara-gym reproduce`` and a short suite evaluation of AFxTSMC and the pretrained
residual agent give the numbers recorded in ``tests/data/bit_identity.json``, to the
spread another CPU gives.

Pinned configuration: the ``identified`` plant named explicitly, seed 0, and A4 (alone and
as the agent's base) with ρ_res = 1e-6 given explicitly, so that a deliberate change of a
default (the plant reading, A4's ρ_res) does not masquerade as a change of the code's
numbers. What is compared: every metric of every run, per backend (numba, numpy), within
``RTOL`` (the file was computed on one CPU; see the constant). That the code gives the
same numbers bit for bit before and after a change is a same-machine property: run
``PYTHONPATH=tests python tests/fara_app/test_bit_identity.py --record`` on the old tree and on the new
one, on one machine, and compare the two files.

Record (only when a change of numbers is intended and explained), from the tree whose
numbers are the reference: ``PYTHONPATH=tests python tests/fara_app/test_bit_identity.py --record``.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from recorded import assert_recorded

DATA = Path(__file__).resolve().parents[1] / "data"
PINS = DATA / "bit_identity.json"
PLANT = "identified"
RHO_RES = 1e-6  # [rad], A4's ρ_res: given explicitly (see the module docstring)
REPRO_DURATION_S = 2.0  # the shortest reproduction (past the 1.5 s split of Table 2)
SUITE_EPISODES = ("paper", "payload10_offset")  # easy (the agent is A4 there), and one where its gate opens
SUITE_DURATION_S = 4.0  # 2.5 s past the agent's active_after_s = 1.5 s, so its residual acts
AGENT = Path(__file__).resolve().parents[2] / "agents" / "pretrained" / "residual_sac"
BACKENDS = ("numba", "numpy")


def platform_signature() -> dict:
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as feats
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__ as feats
    import platform

    return {"numpy": np.__version__, "machine": platform.machine(),
            "simd": sorted(k for k in ("AVX2", "FMA3", "AVX512F", "AVX512_SKX") if feats.get(k))}


def _numbers(value):
    """Numbers nested as in the results; wall-clock times left out (not results)."""
    if isinstance(value, dict):
        return {k: _numbers(v) for k, v in sorted(value.items()) if "wall" not in k}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_numbers(v) for v in value]
    return value


def _floats(value, path=()):
    """(path, float) for every float leaf of nested results, in order."""
    if isinstance(value, dict):
        for k in sorted(value):
            yield from _floats(value[k], (*path, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _floats(v, (*path, i))
    elif isinstance(value, float):
        yield path, value


def _others(value):
    """Everything of nested results but its floats (flags, reasons, names)."""
    if isinstance(value, dict):
        return {k: _others(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_others(v) for v in value]
    return None if isinstance(value, float) else value


def _pinned_a4(monkeypatch):
    """A4 built without a config (by the reproduction and as the agent's base) gets ρ_res."""
    from controllers.afxtsmc import AFxTSMC, AFxTSMCConfig

    @dataclass(frozen=True)
    class Pinned(AFxTSMCConfig):
        rho_res: float = RHO_RES

    monkeypatch.setattr(AFxTSMC, "config_class", Pinned)


def reproduce_pins(tmp: Path) -> dict:
    from fara_app.reproduce import reproduce

    results = reproduce(tmp / "repro", duration_s=REPRO_DURATION_S, experiments=("example1", "example2"),
                        jobs=1, figures=False, plant=PLANT)
    return {"example1": _numbers(results["example1"]), "example2": _numbers(results["example2"])}


def suite_pins() -> dict:
    from agents.evaluate import build_candidates
    from agents.suite_eval import run_suite
    from agents.suites import Episode, suite

    episodes = [Episode(e.name, e.seed, {**e.options, "plant": PLANT}, e.hard)
                for e in suite("test") if e.name in SUITE_EPISODES]
    results = run_suite(episodes, list(build_candidates(["A4"], [str(AGENT)])), SUITE_DURATION_S, progress=False)
    return _numbers(results)


def compute_pins(tmp: Path) -> dict:
    return {"reproduce": reproduce_pins(tmp), "suite": suite_pins()}


def _record() -> None:
    import tempfile

    class _Patch:  # monkeypatch outside pytest
        def setattr(self, obj, name, value):
            setattr(obj, name, value)

    _pinned_a4(_Patch())
    pins = {"platform": platform_signature()}
    for backend in BACKENDS:
        os.environ["FARA_GYM_BACKEND"] = backend
        with tempfile.TemporaryDirectory() as tmp:
            pins[backend] = compute_pins(Path(tmp))
    PINS.write_text(json.dumps(pins, indent=1, sort_keys=True) + "\n")


# The file was computed on one CPU. Measured: the same pins computed on another x86-64 CPU
# (AVX-512) and as three other CPUs would (scripts/cross_cpu.py's targets) differ by at
# most RTOL_MEASURED relative (the agent's overshoot on payload10_offset, where its
# residual acts; every reproduction number by ≤ 3e-10: 2 s is too short for A1's
# switching to amplify a last-bit difference). The tolerance is 25x that.
RTOL_MEASURED = 4.1e-8
RTOL = 1e-6


@pytest.mark.slow  # 15 s (numba) and ~40 s (numpy) on a 2-core machine
@pytest.mark.parametrize("backend", BACKENDS)
def test_reproduce_and_suite_evaluation_give_the_recorded_numbers(backend, tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")  # the pretrained agent
    if backend == "numba":
        pytest.importorskip("numba")
    pins = json.loads(PINS.read_text())
    monkeypatch.setenv("FARA_GYM_BACKEND", backend)
    _pinned_a4(monkeypatch)
    got, ref = compute_pins(tmp_path), pins[backend]
    assert _others(got) == _others(ref)  # every flag, reason and name, and the same shape
    (paths, values), (_, recorded) = (zip(*_floats(x)) for x in (got, ref))
    for path, value, expected in zip(paths, values, recorded):
        assert_recorded(value, expected, rtol=RTOL, err_msg="/".join(map(str, path)),
                        why=f"recorded on another CPU: 25x the measured spread {RTOL_MEASURED:g}")


def test_the_pins_cover_what_they_claim():
    # Every reproduction run and every (candidate, episode) pair is in the record, so a
    # comparison cannot pass by comparing nothing.
    pins = json.loads(PINS.read_text())
    for backend in BACKENDS:
        rec = pins[backend]
        assert set(rec["reproduce"]["example2"]["methods"]) == {"A1", "A2", "A3", "A4"}
        assert set(rec["suite"]) == {"A4", "residual_sac"}
        for label in rec["suite"]:
            assert set(rec["suite"][label]) == set(SUITE_EPISODES)
    # The agent's residual acted where its gate opens (else its rows would only repeat A4's),
    # and nowhere else: on the easy episode it is A4, bit for bit, by construction.
    for backend in BACKENDS:
        suite_pins = pins[backend]["suite"]
        assert suite_pins["residual_sac"]["paper"] == suite_pins["A4"]["paper"]
        for episode in SUITE_EPISODES[1:]:
            assert suite_pins["residual_sac"][episode] != suite_pins["A4"][episode], episode


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python tests/fara_app/test_bit_identity.py --record")
    _record()
