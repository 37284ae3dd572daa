"""Restructuring changes no number (issue 15): a short ``fara-gym reproduce`` and a short
suite evaluation of AFxTSMC and the pretrained residual agent give, bit for bit, the
numbers recorded on ``main`` before the restructuring of the tests and the validation.

Pinned configuration: the ``identified`` plant named explicitly, seed 0, and A4 (alone and
as the agent's base) with ρ_res = 1e-6 given explicitly, so that a deliberate change of a
default (the plant reading, A4's ρ_res) does not masquerade as a restructuring bug. What
is compared: every metric of every run as the exact float (its ``repr``), and the SHA-256
of every array of every saved reproduction trace (decompressed, so zlib's version does not
enter). Recorded per backend (numba, numpy); like ``tests/data/controllers_reference.json``
it is only promised on the numpy build and CPU features it was recorded on, and skips
elsewhere, naming the difference.

Record (only when a change of numbers is intended and explained), from the tree whose
numbers are the reference: ``python tests/fara_app/test_bit_identity.py --record``.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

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


def _exact(value):
    """Numbers as their exact ``repr``, nested; wall-clock times left out (not results)."""
    if isinstance(value, dict):
        return {k: _exact(v) for k, v in sorted(value.items()) if "wall" not in k}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_exact(v) for v in np.asarray(value).tolist()] if isinstance(value, np.ndarray) \
            else [_exact(v) for v in value]
    if isinstance(value, float):
        return repr(value)
    return value


def _pinned_a4(monkeypatch):
    """A4 built without a config (by the reproduction and as the agent's base) gets ρ_res."""
    from controllers.afxtsmc import AFxTSMC, AFxTSMCConfig

    @dataclass(frozen=True)
    class Pinned(AFxTSMCConfig):
        rho_res: float = RHO_RES

    monkeypatch.setattr(AFxTSMC, "config_class", Pinned)


def reproduce_pins(tmp: Path) -> dict:
    from fara_app.reproduce import reproduce

    out = tmp / "repro"
    results = reproduce(out, duration_s=REPRO_DURATION_S, experiments=("example1", "example2"), jobs=1,
                        figures=False, plant=PLANT)
    pins = {"example1": _exact(results["example1"]), "example2": _exact(results["example2"]), "traces": {}}
    for npz in sorted((out / "runs").glob("*.npz")):
        with np.load(io.BytesIO(npz.read_bytes())) as data:
            pins["traces"][npz.stem] = {k: hashlib.sha256(np.ascontiguousarray(data[k]).tobytes()).hexdigest()
                                        for k in sorted(data.files)}
    return pins


def suite_pins() -> dict:
    from agents.evaluate import build_candidates
    from agents.suite_eval import run_suite
    from agents.suites import Episode, suite

    episodes = [Episode(e.name, e.seed, {**e.options, "plant": PLANT}, e.hard)
                for e in suite("test") if e.name in SUITE_EPISODES]
    results = run_suite(episodes, list(build_candidates(["A4"], [str(AGENT)])), SUITE_DURATION_S, progress=False)
    return _exact(results)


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


@pytest.mark.slow  # 15 s (numba) and ~40 s (numpy) on the shared 2-core machine
@pytest.mark.parametrize("backend", BACKENDS)
def test_reproduce_and_suite_evaluation_are_bit_identical_to_main(backend, tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")  # the pretrained agent
    if backend == "numba":
        pytest.importorskip("numba")
    pins = json.loads(PINS.read_text())
    if pins["platform"] != platform_signature():
        pytest.skip(f"pins recorded on {pins['platform']}, this is {platform_signature()}")
    monkeypatch.setenv("FARA_GYM_BACKEND", backend)
    _pinned_a4(monkeypatch)
    got = compute_pins(tmp_path)
    ref = pins[backend]
    assert got["reproduce"]["traces"] == ref["reproduce"]["traces"]
    assert got["reproduce"]["example1"] == ref["reproduce"]["example1"]
    assert got["reproduce"]["example2"] == ref["reproduce"]["example2"]
    assert got["suite"] == ref["suite"]


def test_the_pins_cover_what_they_claim():
    # Every reproduction run and every (candidate, episode) pair is in the record, so a
    # comparison cannot pass by comparing nothing.
    pins = json.loads(PINS.read_text())
    for backend in BACKENDS:
        rec = pins[backend]
        assert set(rec["reproduce"]["traces"]) == {"example1", "A1", "A2", "A3", "A4"}
        assert all(len(arrays) >= 5 for arrays in rec["reproduce"]["traces"].values())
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
