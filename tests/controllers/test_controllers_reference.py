"""Every controller's numbers agree with a recorded reference, to the spread another CPU gives.

The reference (``tests/data/controllers_reference.npz``) is an open-loop replay: one
recorded observation sequence (A4 in closed loop on the paper's setup, 600 steps, then a
second episode of 150 steps that starts again at t = 0) is fed to every controller and
config, and each returned torque and internal array is stored
(``controllers_reference_outputs.npz``). Open loop, so that the reference does not depend
on the simulator (the env may change its step path without changing a controller's
numbers); the arm's parameters are stored too, so a new URDF reading does not change the
nominal model under the test either. 600 steps cover both branches of A4's adaptation on
every joint (|s| < ρ_res from step 166, 226, 205).

The outputs were computed on one CPU; numpy's exp/log/pow and glibc's libm are chosen per
CPU, so another CPU agrees to ``REL`` of each array's size, not bit for bit (the numpy
path against the compiled one on one machine is bit for bit: test_controllers_kernel.py).
Re-record (only when a change of numbers is intended and explained) with
``PYTHONPATH=tests python tests/controllers/test_controllers_reference.py --record``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

from recorded import assert_recorded, normwise

DATA = Path(__file__).resolve().parents[1] / "data"
OBS_FILE = DATA / "controllers_reference.npz"
OUT_FILE = DATA / "controllers_reference_outputs.npz"
EPISODE_STARTS = (0, 600)
# Measured: the replay computed as three other CPUs would (scripts/cross_cpu.py's targets)
# differs from this CPU's by at most REL_MEASURED of an array's largest magnitude (the
# equivalent-control terms through the BLAS kernels; no switching term changed sign). Open
# loop, so nothing amplifies it; the tolerance is ~125x that, room for numpy's AVX-512
# exp/log/pow (within 4 ulp, as libm's variants are) on a CPU not measured here.
REL_MEASURED = 7.9e-15
REL = 1e-12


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


def _record_observations() -> None:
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


def replay_all() -> dict[str, np.ndarray]:
    """Every case's replay on the numpy path, keyed ``case/array``."""
    os.environ["FARA_GYM_BACKEND"] = "numpy"
    data = np.load(OBS_FILE)
    model = nominal_model(data)
    return {f"{name}/{k}": v for name, (cls, cfg) in _cases().items()
            for k, v in replay(cls, cfg, model, data["obs"]).items()}


@pytest.mark.parametrize("name", list(_cases()))
def test_numpy_path_gives_the_recorded_reference(name, monkeypatch):
    monkeypatch.setenv("FARA_GYM_BACKEND", "numpy")
    data, ref = np.load(OBS_FILE), np.load(OUT_FILE)
    cls, cfg = _cases()[name]
    got = replay(cls, cfg, nominal_model(data), data["obs"])
    assert {f"{name}/{k}" for k in got} == {k for k in ref.files if k.startswith(name + "/")}
    for key, value in got.items():
        expected = ref[f"{name}/{key}"]
        assert_recorded(value, expected, atol=normwise(expected, REL), err_msg=f"{name}/{key}",
                        why=f"recorded on another CPU: ~125x the measured spread {REL_MEASURED:g}")


if __name__ == "__main__":
    if sys.argv[1:] not in (["--record"], ["--record", "--observations"]):
        sys.exit("usage: python tests/controllers/test_controllers_reference.py --record [--observations]")
    if sys.argv[2:]:
        _record_observations()
    np.savez_compressed(OUT_FILE, **replay_all())
