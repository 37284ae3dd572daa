"""The controllers' and observers' typed configurations: validation and Table 1 defaults.

Unit tests: no PyBullet.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from controllers import (AFxTSMCConfig, ATDCConfig, ComputedTorqueConfig, FTSMCConfig,
                         FxTDOGains, NTSMCConfig, SMCConfig, TOSMOGains, make_observer)

NAN, INF = float("nan"), float("inf")

# (config class, field, invalid value). Each must raise ValueError naming the field.
INVALID = [
    # A1 FTSMC: α1, γ1, κ1, Λ1 > 0; 0 < ω1 < 1; e_floor > 0.
    *[(FTSMCConfig, f, v) for f in ("alpha1", "gamma1", "kappa1", "lambda1", "e_floor")
      for v in (-1.0, 0.0, NAN, INF)],
    *[(FTSMCConfig, "omega1", v) for v in (0.0, 1.0, 1.5, -0.5, NAN)],
    # A2 NTSMC: ϖ2, κ2, Λ2 > 0.
    *[(NTSMCConfig, f, v) for f in ("varpi2", "kappa2", "lambda2") for v in (-1.0, 0.0, NAN, -INF)],
    # A3 ATDC: every gain > 0, K̂(0) ≥ 0, a known decay reading.
    *[(ATDCConfig, f, v) for f in ("w_bar", "kp", "kd", "alpha", "rho", "lambda3", "iota")
      for v in (-4.0, 0.0, NAN, INF)],
    *[(ATDCConfig, "k0", v) for v in (-1e-9, NAN, INF)],
    (ATDCConfig, "decay", "linear"),
    (ATDCConfig, "decay", ""),
    # A4 AFxTSMC: positive gains, μ1 > 1, ½ < ρ1 < 1, 0 < ρ2 < 1, β, θ̄ ≥ 0.
    *[(AFxTSMCConfig, f, v)
      for f in ("psi1", "kappa1", "psi2", "kappa2", "kappa3", "rho3", "lam", "rho_res",
                "theta0", "upsilon_floor")
      for v in (-1.0, 0.0, NAN, INF)],
    *[(AFxTSMCConfig, "mu1", v) for v in (1.0, 0.9, 0.0, -1.3, NAN, INF)],
    *[(AFxTSMCConfig, "rho1", v) for v in (0.5, 1.0, 0.3, 1.2, NAN)],
    *[(AFxTSMCConfig, "rho2", v) for v in (0.0, 1.0, -0.6, 1.6, NAN)],
    *[(AFxTSMCConfig, f, v) for f in ("beta", "theta_bar") for v in (-0.05, NAN, INF)],
    (AFxTSMCConfig, "gamma_reading", "psi2"),
    (AFxTSMCConfig, "gamma_reading", "PSI2_SQUARED"),
    (AFxTSMCConfig, "decay_reading", "sum"),
    (AFxTSMCConfig, "kappa3_sign", 0.0),
    (AFxTSMCConfig, "kappa3_sign", 0.5),
    (AFxTSMCConfig, "observer", FxTDOGains()),
    # Computed torque and the conventional SMC.
    *[(ComputedTorqueConfig, f, v) for f in ("kp", "kd") for v in (-100.0, 0.0, NAN, INF)],
    *[(SMCConfig, f, v) for f in ("c", "k") for v in (-5.0, 0.0, NAN, INF)],
    # Observers: π1, π2, π3 > 0, ϱ ≥ 0; ξ1, ξ2 > 0, γ ≥ 0.
    *[(TOSMOGains, f, v) for f in ("pi1", "pi2", "pi3") for v in (-1.0, 0.0, NAN, INF)],
    *[(TOSMOGains, "rho", v) for v in (-25.0, NAN, INF)],
    *[(FxTDOGains, f, v) for f in ("xi1", "xi2") for v in (-1.0, 0.0, NAN, INF)],
    *[(FxTDOGains, "gamma", v) for v in (-1.0, NAN, INF)],
    # Not numbers at all.
    (FTSMCConfig, "alpha1", "two"),
    (AFxTSMCConfig, "psi1", None),
    (TOSMOGains, "pi3", [22.0]),
]


@pytest.mark.parametrize("cls, field, value", INVALID,
                         ids=[f"{c.__name__}-{f}={v!r}" for c, f, v in INVALID])
def test_invalid_value_raises_naming_the_field(cls, field, value):
    with pytest.raises(ValueError, match=rf"^{field}\b"):
        cls(**{field: value})


# NTSMC's j and l: positive odd integers with 1 < j/l < 2.
INVALID_J_L = [
    ({"j": 4}, "j"), ({"j": 6, "l": 5}, "j"), ({"l": 2}, "l"), ({"j": 5, "l": 4}, "l"),
    ({"j": -5, "l": -3}, "j"), ({"j": 0}, "j"), ({"j": 5.0}, "j"), ({"l": 3.0}, "l"),
    ({"j": "5"}, "j"),
    ({"j": 3, "l": 3}, "j/l"),  # j/l = 1
    ({"j": 7, "l": 3}, "j/l"),  # j/l = 7/3 > 2
    ({"j": 3, "l": 5}, "j/l"),  # j/l = 3/5 < 1
    ({"j": 9, "l": 3}, "j/l"),  # j/l = 3
]


@pytest.mark.parametrize("kwargs, name", INVALID_J_L, ids=[str(k) for k, _ in INVALID_J_L])
def test_ntsmc_exponents(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{re.escape(name)} must"):
        NTSMCConfig(**kwargs)


def test_ntsmc_accepts_other_odd_exponents():
    config = NTSMCConfig(j=7, l=5)  # j/l = 1.4
    assert (config.j, config.l) == (7, 5)
    assert NTSMCConfig(j=np.int64(5), l=np.int64(3)).j == 5  # numpy integers are integers


@pytest.mark.parametrize("bound", [0.0, -20.0, NAN, INF, "twenty"])
def test_tosmo_from_bound_rejects_invalid_bounds(bound):
    with pytest.raises(ValueError, match=r"^bound\b"):
        TOSMOGains.from_bound(bound)


def test_make_observer_rejects_unknown_kind():
    with pytest.raises(ValueError, match="observer kind"):
        make_observer("observer4", 0.001)


# ---------------------------------------------------------------------- valid boundaries
def test_boundary_values_that_are_allowed():
    assert AFxTSMCConfig(beta=0.0, theta_bar=0.0).beta == 0.0
    assert AFxTSMCConfig(kappa3_sign=1.0).kappa3_sign == 1.0
    assert AFxTSMCConfig(gamma_reading="psi2_half", decay_reading="difference").c_gamma == 1.0
    assert ATDCConfig(k0=0.0, decay="exponential").k0 == 0.0
    assert TOSMOGains(rho=0.0).rho == 0.0  # ϱ = 0 is Observer 1
    assert FxTDOGains(gamma=0.0).gamma == 0.0
    assert FTSMCConfig(omega1=0.999).omega1 == 0.999


def test_numbers_are_stored_as_floats():
    config = FTSMCConfig(alpha1=2, kappa1=np.float32(18.0))
    assert type(config.alpha1) is float and type(config.kappa1) is float


@pytest.mark.parametrize("config", [FTSMCConfig(), NTSMCConfig(), ATDCConfig(), AFxTSMCConfig(),
                                    ComputedTorqueConfig(), SMCConfig(), TOSMOGains(), FxTDOGains()],
                         ids=lambda c: type(c).__name__)
def test_configs_are_frozen(config):
    field = dataclasses.fields(config)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(config, field, 1.0)


# ---------------------------------------------------------------------- Table 1
def _values(config, names):
    return tuple(getattr(config, n) for n in names)


def test_ftsmc_defaults_are_table1():
    assert _values(FTSMCConfig(), ("alpha1", "gamma1", "kappa1", "omega1", "lambda1")) == (
        2.0, 2.0, 18.0, 0.8, 7.0)


def test_ntsmc_defaults_are_table1():
    assert _values(NTSMCConfig(), ("varpi2", "j", "l", "kappa2", "lambda2")) == (0.6, 5, 3, 18.0, 7.0)


def test_atdc_paper_is_table1_and_the_default_differs_only_in_w_bar():
    paper = ATDCConfig.paper()
    assert paper.w_bar == 4
    assert _values(paper, ("kp", "kd", "alpha", "rho", "iota", "lambda3")) == (
        4.0, 4.0, 0.3, 0.1, 0.001, 4.0)
    # The documented deviation: W̄ = 1 (TDE stability on this arm), nothing else.
    assert dataclasses.replace(paper, w_bar=1.0) == ATDCConfig()


def test_afxtsmc_defaults_are_table1():
    names = ("psi1", "kappa1", "mu1", "rho1", "psi2", "kappa2", "rho2", "kappa3", "rho3", "lam", "beta")
    assert _values(AFxTSMCConfig(), names) == (0.2, 3.0, 1.3, 0.6, 2.0, 22.0, 0.6, 0.1, 1.2, 0.05, 0.05)
    assert AFxTSMCConfig().observer == TOSMOGains()  # Observer 3 with the paper's L = 20
    assert AFxTSMCConfig().kappa3_sign == -1.0  # the sign the Lyapunov step needs
    assert AFxTSMCConfig().c_gamma == 4.0  # ψ2² with ψ2 = 2


def test_afxtsmc_settling_bound():
    # T_max = 1/(ψ1(μ1−1)) + 1/(κ1(1−ρ1)) = 1/0.06 + 1/1.2 = 17.5 s with Table 1.
    assert AFxTSMCConfig().settling_bound == pytest.approx(1.0 / 0.06 + 1.0 / 1.2, rel=1e-12)


def test_tosmo_defaults_are_table1_and_follow_from_l_20():
    assert _values(TOSMOGains(), ("pi1", "pi2", "pi3", "rho")) == (5.4288, 9.486, 22.0, 25.0)
    gains = TOSMOGains.from_bound(20.0)
    # Table 1 prints π1 = 5.4288, π2 = 9.486, π3 = 22: equal to one unit of the last
    # printed digit (2·20^(1/3) = 5.42884, 1.5·40^(1/2) = 9.48683, 1.1·20 = 22).
    assert abs(gains.pi1 - 5.4288) < 1e-4
    assert abs(gains.pi2 - 9.486) < 1e-3
    assert gains.pi3 == pytest.approx(22.0, rel=1e-12)
    assert gains.rho == 25.0
    assert TOSMOGains.from_bound(20.0, rho=0.0).rho == 0.0


def test_fast_observer_uses_l_40():
    config = AFxTSMCConfig.fast_observer()
    assert config.observer == TOSMOGains.from_bound(40.0)
    assert dataclasses.replace(config, observer=TOSMOGains()) == AFxTSMCConfig()
    assert AFxTSMCConfig.fast_observer(30.0).observer.pi3 == pytest.approx(33.0)


def test_observer1_is_tosmo_without_rho():
    observer1, observer3 = make_observer("observer1", 0.001), make_observer("observer3", 0.001)
    assert observer1.gains == dataclasses.replace(TOSMOGains(), rho=0.0)
    assert observer3.gains == TOSMOGains()


def test_fxtdo_defaults_follow_the_documented_rule():
    gains = FxTDOGains()
    assert gains.xi1 == pytest.approx(2.0 * math.sqrt(20.0))
    assert gains.xi2 * 0.5 == pytest.approx(1.1 * 20.0)  # ξ2·½ = 1.1 L
    assert gains.gamma == 1.0
