"""A1: finite-time sliding-mode control (FTSMC, eq. 31)."""

from __future__ import annotations

from dataclasses import dataclass

from controllers.base import SlidingModePolicy
from controllers.laws import ftsmc_law, ftsmc_step, record_type
from controllers.config import POSITIVE, check_fields


@dataclass(frozen=True)
class FTSMCConfig:
    """Table 1 (A1): α1 = 2, γ1 = 2, κ1 = 18, ω1 = 0.8, Λ1 = 7.

        s = ė1 + α1 e1 + γ1 [e1]^ω1
        u = −Z⁻¹ (H + (α1 + γ1 ω1 |e1|^(ω1−1)) ė1 + Λ1 s + κ1 sign(s))

    ``e_floor`` [rad]: |e1| is floored there inside |e1|^(ω1−1), which is unbounded at
    e1 = 0. The term is a damping gain on ė1 that must stay below ~2/dt for the sampled
    loop; at 1e-9 rad it is γ1 ω1 · 1e-9^(−0.2) ≈ 100 1/s, far from 2000, and the
    steady-state errors of A1 (≳1e-5 rad, set by the κ1 sign(s) chattering) never reach
    it, so the floor changes no result (measured in the tests).
    """

    alpha1: float = 2.0
    gamma1: float = 2.0
    kappa1: float = 18.0
    omega1: float = 0.8
    lambda1: float = 7.0
    e_floor: float = 1e-9

    def __post_init__(self) -> None:
        check_fields(self, {"alpha1": POSITIVE, "gamma1": POSITIVE, "kappa1": POSITIVE,
                            "omega1": (0.0, 1.0, True, True), "lambda1": POSITIVE,
                            "e_floor": POSITIVE})


FTSMCParams = record_type(FTSMCConfig, "FTSMCParams")  # what ``ftsmc_law`` reads


class FTSMC(SlidingModePolicy):
    """A1. The law is ``controllers.laws.ftsmc_law``; with a numba-backed nominal model each
    call is one compiled step (``controllers.laws.ftsmc_step``) calling the same law."""

    config_class, params_class = FTSMCConfig, FTSMCParams
    law, step = staticmethod(ftsmc_law), staticmethod(ftsmc_step)
