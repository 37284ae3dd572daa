"""The compiled A4 step (``controllers.laws.afxtsmc_step``) against the numpy path, on every
config field that selects a branch and on every preset.

Both paths call the same law functions (``controllers.laws``); what differs is the nominal
model (13-term sums in another order, a 3×3 solve by cofactors instead of LAPACK) and the
3×3 products. The replay is the open-loop observation sequence of
``test_controllers_reference`` (two episodes; both branches of eq. 19 on every joint).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers import AFxTSMC, AFxTSMCConfig
from controllers.afxtsmc import AFxTSMCParams, DECAY_READINGS, GAMMA_READINGS, afxtsmc_params
from fara_gym import kernels
from test_controllers_reference import OBS_FILE, nominal_model, replay

# Every field of AFxTSMCConfig that selects a branch of a law, with every value it takes.
BRANCHES = {"gamma_reading": GAMMA_READINGS, "decay_reading": DECAY_READINGS,
            "kappa3_sign": (-1.0, 1.0)}
# The replay is two transients (0.6 s and 0.15 s from reset): |s| crosses 1e-3 on every
# joint, but on some joint never falls below ρ_res = 1e-6 (measured: the both-branches
# check below fails with it; the default is now 2e-7, lower still), so ρ_res = 1e-3 makes
# both branches run.
RHO_RES = 1e-3
CONFIGS = {f"{field}={value}": AFxTSMCConfig(**{field: value}, rho_res=RHO_RES)
           for field, values in BRANCHES.items() for value in values}
CONFIGS["preset=fast_observer"] = dataclasses.replace(AFxTSMCConfig.fast_observer(), rho_res=RHO_RES)
CONFIGS["all_non_default"] = AFxTSMCConfig(gamma_reading="psi2_half", decay_reading="difference",
                                           kappa3_sign=1.0, observer=AFxTSMCConfig.fast_observer().observer,
                                           rho_res=RHO_RES)


def test_every_branching_field_is_covered():
    # A new string reading or sign field must be added to BRANCHES (it would select a
    # branch the comparison below never runs).
    branching = {f.name for f in dataclasses.fields(AFxTSMCConfig)
                 if f.type == "str" or f.name.endswith("_sign")}
    assert branching == set(BRANCHES)


def test_record_carries_every_numeric_field_by_name():
    config = AFxTSMCConfig(psi1=0.3, lam=0.07, theta0=0.2, kappa3_sign=1.0)
    record = afxtsmc_params(config)
    numeric = [f.name for f in dataclasses.fields(AFxTSMCConfig) if f.type == "float"]
    assert list(AFxTSMCParams._fields[:len(numeric)]) == numeric
    for name in numeric:
        assert getattr(record, name) == getattr(config, name), name
    assert record.decay_product is True and record.c_gamma == config.c_gamma
    assert afxtsmc_params(AFxTSMCConfig(decay_reading="difference")).decay_product is False


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("name", list(CONFIGS))
def test_compiled_step_matches_numpy_on_every_branch(name, monkeypatch):
    data = np.load(OBS_FILE)
    config = CONFIGS[name]
    out = {}
    for backend in ("numba", "numpy"):
        monkeypatch.setenv("FARA_GYM_BACKEND", backend)
        model = nominal_model(data)
        assert model.backend == backend
        out[backend] = replay(AFxTSMC, config, model, data["obs"])
    fast, ref = out["numba"], out["numpy"]
    # Both branches of eq. 19 ran on every joint, in both paths.
    small = np.abs(ref["s"]) < config.rho_res
    assert small.any(axis=0).all() and (~small).any(axis=0).all()
    assert set(fast) == set(ref)
    for key in ref:
        # Measured on this replay: ≤ 2.9e-13 N·m on torques up to 160 N·m (1.8e-15
        # relative, a few ulp of the model's reordered sums), ≤ 1.1e-16 on θ̂, 0 on D̂.
        # Bound: 1e-12 of each quantity's peak (≥ 1), ~500× the measured; a wrong branch,
        # parameter or slot differs by orders of magnitude more.
        scale = max(np.abs(ref[key]).max(), 1.0)
        np.testing.assert_allclose(fast[key], ref[key], rtol=0, atol=1e-12 * scale, err_msg=key)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_per_element_adaptation_is_the_array_adaptation(name):
    # afxtsmc_adapt_one (the compiled step's form: only the branch taken is evaluated) and
    # afxtsmc_adapt (numpy: both branches, then select) composed from the same growth and
    # decay-rate laws, compared in plain Python on both sides of ρ_res.
    from controllers.laws import afxtsmc_adapt, afxtsmc_adapt_one

    p = afxtsmc_params(CONFIGS[name])
    rng = np.random.default_rng(5)
    s = np.concatenate((rng.uniform(-0.3, 0.3, 200), rng.uniform(-2e-3, 2e-3, 200), [0.0, p.rho_res, -p.rho_res]))
    theta = rng.uniform(0.0, 3.0, s.size)
    s_gain = rng.uniform(0.1, 400.0, s.size)
    both = afxtsmc_adapt(theta, s, s_gain, p, 1e-3)
    one = np.array([afxtsmc_adapt_one(t, x, g, p, 1e-3) for t, x, g in zip(theta, s, s_gain)])
    assert (np.abs(s) >= p.rho_res).any() and (np.abs(s) < p.rho_res).any()
    # numpy's array exp may dispatch to SIMD code and its scalar exp not: ≤ 1 ulp apart,
    # so θ̂ ≤ 3 rad/s² agrees to 2 ulp of its value.
    np.testing.assert_allclose(one, both, rtol=4.5e-16, atol=0)
