"""A2: nonsingular terminal sliding-mode control (NTSMC, eq. 32)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.base import SlidingModePolicy
from controllers.laws import ntsmc_law, ntsmc_step, record_type
from controllers.config import POSITIVE, check_fields


@dataclass(frozen=True)
class NTSMCConfig:
    """Table 1 (A2): ϖ2 = 0.6, j = 5, l = 3, κ2 = 18, Λ2 = 7.

    The extracted surface is garbled; this is the reading consistent with the printed
    u_eq (PAPER_SPEC §5):

        F(e1) = (1 + e1²)^(j/l) arctan(e1)
        s = F(e1) + ϖ2 [ė1]^(j/l)
        u = −Z⁻¹ (H + (l/(ϖ2 j)) F'(e1) [ė1]^(2 − j/l) + Λ2 s + κ2 sign(s))

    which gives ṡ = ϖ2 (j/l) |ė1|^(j/l − 1) (−Λ2 s − κ2 sign(s) + D) on the nominal
    model: no singularity, since 2 − j/l > 0. j, l must be positive odd integers with
    1 < j/l < 2.
    """

    varpi2: float = 0.6
    j: int = 5
    l: int = 3  # noqa: E741 (the paper's name)
    kappa2: float = 18.0
    lambda2: float = 7.0

    def __post_init__(self) -> None:
        check_fields(self, {"varpi2": POSITIVE, "kappa2": POSITIVE, "lambda2": POSITIVE})
        for name in ("j", "l"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v > 0 and v % 2 == 1):
                raise ValueError(f"{name} must be a positive odd integer, got {v!r}")
        if not 1.0 < self.j / self.l < 2.0:
            raise ValueError(f"j/l must be in (1, 2), got j={self.j}, l={self.l}")


NTSMCParams = record_type(NTSMCConfig, "NTSMCParams")  # what ``ntsmc_law`` reads (j, l as floats)


class NTSMC(SlidingModePolicy):
    """A2. The law is ``controllers.laws.ntsmc_law``; with a numba-backed nominal model each
    call is one compiled step (``controllers.laws.ntsmc_step``) calling the same law."""

    config_class, params_class = NTSMCConfig, NTSMCParams
    law, step = staticmethod(ntsmc_law), staticmethod(ntsmc_step)
