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


# ---------------------------------------------------------------------- A1–A3, CT, SMC
def _compiled_cases():
    from controllers import (ATDC, ATDCConfig, ComputedTorque, ConventionalSMC, FTSMC, FTSMCConfig,
                             NTSMC, SMCConfig)
    from controllers.atdc import DECAY_READINGS as ATDC_DECAY
    from controllers.smc import REACHING_LAWS

    cases = {"A1": (FTSMC, None, {}), "A2": (NTSMC, None, {}), "CT": (ComputedTorque, None, {}),
             # e_floor above the replay's smallest |e1| so that both sides of the floor run.
             "A1_floor": (FTSMC, FTSMCConfig(e_floor=1e-4), {}),
             "A3_paper": (ATDC, ATDCConfig.paper(), {}),
             # ρ = 1 rad/s: ‖s‖ crosses it during the replay's transients (both branches).
             **{f"A3_{d}": (ATDC, ATDCConfig(decay=d, rho=1.0), {}) for d in ATDC_DECAY},
             **{f"SMC_{r}": (ConventionalSMC, SMCConfig(reaching=r), {}) for r in REACHING_LAWS},
             "SMC_no_observers": (ConventionalSMC, None, {"observers": ()}),
             "SMC_observer2_first": (ConventionalSMC, None, {"observers": ("observer2", "observer3")})}
    return cases


def _replay_with(cls, config, model, obs, extra):
    ctrl = cls(model, 1e-3, np.full(3, 1000.0), config, **extra)
    out: dict[str, list] = {}
    for k in range(len(obs)):
        action, _ = ctrl.predict(obs[k][None], episode_start=np.array([k in (0, 600)]))
        for name, value in {"action": action, **ctrl.internals}.items():
            out.setdefault(name, []).append(np.array(value[0], dtype=np.float64))
    return ctrl, {name: np.stack(v) for name, v in out.items()}


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("name", list(_compiled_cases()))
def test_compiled_steps_of_a1_a3_ct_smc_match_numpy(name, monkeypatch):
    data = np.load(OBS_FILE)
    cls, config, extra = _compiled_cases()[name]
    out, ctrls = {}, {}
    for backend in ("numba", "numpy"):
        monkeypatch.setenv("FARA_GYM_BACKEND", backend)
        model = nominal_model(data)
        assert model.backend == backend
        ctrls[backend], out[backend] = _replay_with(cls, config, model, data["obs"], extra)
    fast, ref = out["numba"], out["numpy"]
    assert set(fast) == set(ref)
    if name.startswith("A3_") and name != "A3_paper":
        # Both branches of eq. 35 ran (‖s‖ on both sides of ρ).
        big = np.linalg.norm(ref["s"], axis=-1) >= config.rho
        assert big.any() and (~big).any()
    if name == "A1_floor":
        small = np.abs(data["obs"][:, 0:3] - data["obs"][:, 6:9]) < config.e_floor
        assert small.any() and (~small).any()
    for key in ref:
        # The compiled steps call the same law functions; they differ from numpy in the
        # nominal model's sums (reordered), the 3×3 products (a loop, not BLAS), the
        # observers' solve (cofactors, not LAPACK) and libm's pow/exp/arctan where numpy's
        # SIMD loops differ by ≤ 1 ulp (measured: ~5% of arguments). Over this 750-step
        # replay (open loop: no feedback amplifies a difference) the largest difference
        # measured is 5.0e-16 of a quantity's peak (A2's u_eq); 1e-13 of the peak (≥ 1)
        # is 200× that, and a wrong branch, parameter, slot or sign differs by orders of
        # magnitude more.
        scale = max(np.abs(ref[key]).max(), 1.0)
        np.testing.assert_allclose(fast[key], ref[key], rtol=0, atol=1e-13 * scale, err_msg=key)
    if cls.__name__ == "ConventionalSMC":
        # The observers' public state stays current through the compiled step.
        for o_name, o in ctrls["numba"].observers.items():
            r = ctrls["numpy"].observers[o_name]
            for f in ("v1", "v2", "d_hat", "q_prev", "h_prev"):
                np.testing.assert_allclose(getattr(o, f), getattr(r, f), rtol=0,
                                           atol=1e-13 * max(np.abs(getattr(r, f)).max(), 1.0), err_msg=f)


def test_compiled_cases_cover_every_branching_field():
    from controllers import ATDCConfig, SMCConfig

    # A string reading of A3 or the SMC selects a branch of its law: each value is a case above.
    names = " ".join(_compiled_cases())
    for cfg, prefix in ((ATDCConfig, "A3_"), (SMCConfig, "SMC_")):
        for f in dataclasses.fields(cfg):
            if f.type == "str":
                from controllers.atdc import DECAY_READINGS as A
                from controllers.smc import REACHING_LAWS as R
                for value in {"decay": A, "reaching": R}[f.name]:
                    assert f"{prefix}{value}" in names


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
def test_compiled_episode_boundaries_are_predicts_numpy_checks():
    # predict's compiled prologue (a running batch) against its numpy form: the same reset
    # flags for time at 0, time going back, time going on and episode_start, and a NaN or
    # inf anywhere refused with nothing written.
    from controllers.base import _episode_boundaries

    rng = np.random.default_rng(3)
    n = 64
    obs = rng.normal(size=(n, 19))
    prev = rng.uniform(0.0, 1.0, n)
    obs[:, 18] = np.where(rng.random(n) < 0.3, 0.0, prev + rng.uniform(-0.5, 0.5, n))
    start = rng.random(n) < 0.2
    expected = start | (obs[:, 18] == 0.0) | (obs[:, 18] < prev)
    assert expected.any() and (~expected).any()
    got, t = np.empty(n, dtype=bool), prev.copy()
    assert _episode_boundaries(obs, start, t, got)
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(t, obs[:, 18])
    for bad in (np.nan, np.inf, -np.inf):
        for where in ((0, 0), (n - 1, 18), (7, 9)):
            o, t, r = obs.copy(), prev.copy(), np.zeros(n, dtype=bool)
            o[where] = bad
            assert not _episode_boundaries(o, start, t, r)
            np.testing.assert_array_equal(t, prev)
            assert not r.any()


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
def test_a_refused_observation_leaves_a_running_controller_unchanged(monkeypatch):
    from controllers import AFxTSMC

    data = np.load(OBS_FILE)
    obs = data["obs"]
    runs = []
    for poison in (False, True):
        ctrl = AFxTSMC(nominal_model(data), 1e-3, np.full(3, 1000.0))
        out = []
        for k in range(40):
            if poison and k == 20:
                bad = obs[k][None].copy()
                bad[0, 4] = np.nan
                with pytest.raises(ValueError, match="NaN"):
                    ctrl.predict(bad, episode_start=np.array([False]))
            out.append(ctrl.predict(obs[k][None], episode_start=np.array([k == 0]))[0])
        runs.append(np.array(out))
    np.testing.assert_array_equal(runs[0], runs[1])
