"""Every controller's numbers are bit-identical to a reference recorded before the laws
were rewritten as pure functions (issue 15).

The reference (``tests/data/controllers_reference.*``) is an open-loop replay: one
recorded observation sequence (A4 in closed loop on the paper's setup, 600 steps, then a
second episode of 150 steps that starts again at t = 0) is fed to every controller and
config; the SHA-256 of each returned torque and internal array is stored. Open loop, so
that the reference does not depend on the simulator (the env may change its step path
without changing a controller's numbers); the arm's parameters are stored too, so a new
URDF reading does not change the nominal model under the test either. 600 steps cover
both branches of A4's adaptation on every joint (|s| < ρ_res from step 166, 226, 205).

Bitwise equality of floating-point results is only promised on the same numpy build and
CPU features (numpy's exp/log/pow dispatch to SIMD code by CPU), so on another platform the
test skips, naming the difference. Re-record (only when a change of numbers is intended
and explained) with ``python tests/controllers/test_controllers_reference.py --record``.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1] / "data"
OBS_FILE, HASH_FILE = DATA / "controllers_reference.npz", DATA / "controllers_reference.json"
EPISODE_STARTS = (0, 600)


def _cases():
    from dataclasses import replace

    from controllers import (AFxTSMC, AFxTSMCConfig, ATDC, ATDCConfig, ComputedTorque,
                             ConventionalSMC, FTSMC, NTSMC)

    return {
        "A1": (FTSMC, None), "A2": (NTSMC, None), "CT": (ComputedTorque, None),
        "A3": (ATDC, None), "A3_exponential": (ATDC, ATDCConfig(decay="exponential")),
        "A3_paper": (ATDC, ATDCConfig.paper()),
        # Recorded with ρ_res = 1e-3, the default until issue 11 moved it (now 2e-7, a
        # deliberate change of a free parameter, docs/plant_identification.md): pinned so
        # the recorded hashes keep guarding the law itself.
        "A4": (AFxTSMC, AFxTSMCConfig(rho_res=1e-3)),
        "A4_difference": (AFxTSMC, AFxTSMCConfig(decay_reading="difference", rho_res=1e-3)),
        "A4_kappa3_plus": (AFxTSMC, AFxTSMCConfig(kappa3_sign=1.0, rho_res=1e-3)),
        "A4_psi2_half": (AFxTSMC, AFxTSMCConfig(gamma_reading="psi2_half", rho_res=1e-3)),
        "A4_fast_observer": (AFxTSMC, replace(AFxTSMCConfig.fast_observer(), rho_res=1e-3)),
        "SMC": (ConventionalSMC, None),
    }


def platform_signature() -> dict:
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as feats
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__ as feats
    return {"numpy": np.__version__, "machine": platform.machine(),
            "simd": sorted(k for k in ("AVX2", "FMA3", "AVX512F", "AVX512_SKX") if feats.get(k))}


def nominal_model(data):
    """The nominal model (0.85 × the arm) from the stored parameters, on the current backend."""
    from fara_gym.model import ArmParameters, RobotModel

    params = ArmParameters(**{k[6:]: data[k] for k in data.files if k.startswith("param_")})
    return RobotModel(params, scale=float(data["scale"]))


def replay(cls, config, model, obs, dt=1e-3, torque_limit=1000.0):
    """Torques and internals (steps, 3) of a controller fed the recorded observations."""
    ctrl = cls(model, dt, np.full(3, torque_limit), config)
    out: dict[str, list] = {}
    for k in range(len(obs)):
        action, _ = ctrl.predict(obs[k][None], episode_start=np.array([k in EPISODE_STARTS]))
        for name, value in {"action": action, **ctrl.internals}.items():
            out.setdefault(name, []).append(np.array(value[0], dtype=np.float64))
    return {name: np.stack(v) for name, v in out.items()}


def digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype=np.float64).tobytes()).hexdigest()


def _record() -> None:
    os.environ["FARA_GYM_BACKEND"] = "numpy"
    from controllers import AFxTSMC
    from fara_gym.env import FaraAT2Env

    env = FaraAT2Env()
    policy = AFxTSMC.from_env(env)
    seq = []
    for n_steps in (EPISODE_STARTS[1], 150):
        obs, _ = env.reset(seed=0)
        for k in range(n_steps):
            seq.append(obs.copy())
            action, _ = policy.predict(obs[None], episode_start=np.array([k == 0]))
            obs, *_ = env.step(action[0])
    p = env.nominal_model.params
    DATA.mkdir(exist_ok=True)
    np.savez_compressed(OBS_FILE, obs=np.array(seq), scale=env.nominal_model.scale,
                        **{f"param_{k}": getattr(p, k) for k in
                           ("joint_origins", "com", "mass", "inertia", "tool_offset")})
    env.close()
    data = np.load(OBS_FILE)
    model = nominal_model(data)
    hashes = {name: {k: digest(v) for k, v in replay(cls, cfg, model, data["obs"]).items()}
              for name, (cls, cfg) in _cases().items()}
    HASH_FILE.write_text(json.dumps({"platform": platform_signature(), "hashes": hashes},
                                    indent=1, sort_keys=True) + "\n")


@pytest.mark.parametrize("name", list(_cases()))
def test_numpy_path_is_bit_identical_to_the_recorded_reference(name, monkeypatch):
    ref = json.loads(HASH_FILE.read_text())
    if ref["platform"] != platform_signature():
        pytest.skip(f"reference recorded on {ref['platform']}, this is {platform_signature()}")
    monkeypatch.setenv("FARA_GYM_BACKEND", "numpy")
    data = np.load(OBS_FILE)
    cls, cfg = _cases()[name]
    got = replay(cls, cfg, nominal_model(data), data["obs"])
    assert set(got) == set(ref["hashes"][name])
    for key, value in got.items():
        assert digest(value) == ref["hashes"][name][key], (name, key)


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python tests/controllers/test_controllers_reference.py --record")
    _record()
