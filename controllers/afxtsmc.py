"""A4: the paper's adaptive nonsingular fixed-time sliding-mode control (AFxTSMC).

Observer 3 (modified TOSMO) estimates D; the singularity-free fixed-time sliding function
(eq. 11) and the adaptive reaching law (eq. 15, 19) act on what is left.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from controllers.base import ControllerPolicy, StepModel
from controllers.config import NON_NEGATIVE, POSITIVE, check_fields
from controllers.laws import afxtsmc_adapt, afxtsmc_law, afxtsmc_step, as_record, as_struct, record_type
from controllers.observers import TOSMO, TOSMOGains
from fara_gym.validation import check_sign

GAMMA_READINGS = ("psi2_squared", "psi2_half")
DECAY_READINGS = ("product", "difference")


@dataclass(frozen=True)
class AFxTSMCConfig:
    """Parameters of A4. Table 1: ψ1 = 0.2, κ1 = 3, μ1 = 1.3, ρ1 = 0.6, ψ2 = 2, κ2 = 22,
    ρ2 = 0.6, κ3 = 0.1, ρ3 = 1.2, λ_i = 0.05, β_i = 0.05; Observer 3 with L = 20.

    Sliding function: Υ = ψ1 [e1]^μ1 + ė1, s = e1 + (1/κ1)^(1/ρ1) [Υ]^(1/ρ1).
    Control: u = −Z⁻¹(ψ1 μ1 |e1|^(μ1−1) ė1 + H + D̂) − Z⁻¹ S⁻¹ ė1
             − Z⁻¹(κ2 Γ [s]^ρ2 + θ̂ sign(s)),  S_i = (1/κ1)^(1/ρ1) (1/ρ1) |Υ_i|^(1/ρ1 − 1),
             Γ = diag(1 + c_Γ |s_i|^(2(1−ρ2))).

    Choices where the paper is silent or ambiguous:
    - ``upsilon_floor`` [rad/s] = 1e-3: |Υ_i| is floored there in S (and so in S⁻¹).
      S⁻¹ė1 is a damping gain ρ1 κ1^(1/ρ1) |Υ|^(1 − 1/ρ1) on ė1 that is unbounded at
      Υ = 0; the sampled loop needs it below ~2/dt = 2000 1/s, which sets |Υ| > 8e-5.
      At 1e-3 the gain is at most 374 1/s (a factor 5 of margin). The tests measure the
      effect of the floor on the steady state.
    - ``gamma_reading``: c_Γ of Γ, extracted as "ψ 2 2": ``"psi2_squared"`` (c_Γ = ψ2² = 4,
      default) or ``"psi2_half"`` (c_Γ = ψ2/2 = 1).
    - ``kappa3_sign`` = −1: the sign inside the growth branch, θ̇ = S (|s| + sign·κ3
      [θ̃]^ρ3)/λ; the Lyapunov step needs −κ3 (the extraction lost the minus).
    - ``decay_reading``: the decay branch θ̇ = −(θ/λ)(ρ_res |s| + β e^(−|s|)) as printed
      (``"product"``, default), or ``"difference"``: −(θ/λ)((ρ_res − |s|) + β e^(−|s|)).
      Integrated exactly (θ ← θ·exp(−rate·dt)), so θ keeps its sign, as the paper claims.
    - ``rho_res`` [rad] = 2e-7: the growth/decay boundary on |s_i|. Chosen by the rule of
      docs/plant_identification.md (sweep 1e-3 … 1e-9 on the 1-2-5 series, default plant):
      the lowest worst-joint steady-state RMSE relative to the paper's A4 whose chattering
      stays within 2× the paper's Table 3 on every joint (at 2e-7: ≤ 1.87×, joint 2). At
      1e-3 the growth branch never fires after the transient and θ̂ decays like e^(−t) to
      ~1e-14; from ~5e-6 down it fires again on the disturbance peaks; from 1e-7 down the
      chattering grows past 2× the paper's.
    - ``theta_bar`` [rad/s²] = 1: nominal bound of |D − D̂| after the observer converged.
    - ``theta0`` [rad/s²] = 0.1: θ(0), small and positive (θ = 0 would stay 0 in the
      decay branch).
    - ``observer``: Observer 3's gains; the default is the paper's (L = 20).
      ``AFxTSMCConfig.fast_observer()`` uses L = 40 (see the README for why joint 3 needs it).
    """

    psi1: float = 0.2
    kappa1: float = 3.0
    mu1: float = 1.3
    rho1: float = 0.6
    psi2: float = 2.0
    kappa2: float = 22.0
    rho2: float = 0.6
    kappa3: float = 0.1
    rho3: float = 1.2
    lam: float = 0.05
    beta: float = 0.05
    rho_res: float = 2e-7  # docs/plant_identification.md: the stated rule
    theta_bar: float = 1.0
    theta0: float = 0.1
    upsilon_floor: float = 1e-3
    gamma_reading: str = "psi2_squared"
    kappa3_sign: float = -1.0
    decay_reading: str = "product"
    observer: TOSMOGains = field(default_factory=TOSMOGains)

    def __post_init__(self) -> None:
        check_fields(self, {
            "psi1": POSITIVE, "kappa1": POSITIVE, "mu1": (1.0, np.inf, True, False),
            "rho1": (0.5, 1.0, True, True), "psi2": POSITIVE, "kappa2": POSITIVE,
            "rho2": (0.0, 1.0, True, True), "kappa3": POSITIVE, "rho3": POSITIVE,
            "lam": POSITIVE, "beta": NON_NEGATIVE, "rho_res": POSITIVE,
            "theta_bar": NON_NEGATIVE, "theta0": POSITIVE, "upsilon_floor": POSITIVE})
        if self.gamma_reading not in GAMMA_READINGS:
            raise ValueError(f"gamma_reading must be one of {GAMMA_READINGS}, got {self.gamma_reading!r}")
        if self.decay_reading not in DECAY_READINGS:
            raise ValueError(f"decay_reading must be one of {DECAY_READINGS}, got {self.decay_reading!r}")
        check_sign("kappa3_sign", self.kappa3_sign)
        if not isinstance(self.observer, TOSMOGains):
            raise ValueError(f"observer must be TOSMOGains, got {type(self.observer).__name__}")

    @property
    def c_gamma(self) -> float:
        return self.psi2**2 if self.gamma_reading == "psi2_squared" else self.psi2 / 2.0

    @property
    def settling_bound(self) -> float:
        """T_max = 1/(ψ1(μ1−1)) + 1/(κ1(1−ρ1)) [s] on the sliding surface."""
        return 1.0 / (self.psi1 * (self.mu1 - 1.0)) + 1.0 / (self.kappa1 * (1.0 - self.rho1))

    @classmethod
    def fast_observer(cls, bound: float = 40.0) -> AFxTSMCConfig:
        """Table 1 with Observer 3's gains built from a larger rate bound L."""
        return replace(cls(), observer=TOSMOGains.from_bound(bound))


# What the laws read (``controllers.laws.afxtsmc_law``/``afxtsmc_adapt``): every numeric
# field of the config by name, plus the values the string readings select and the
# surface's constant k = (1/κ1)^(1/ρ1) (computed once, not per element and step).
AFxTSMCParams = record_type(AFxTSMCConfig, "AFxTSMCParams", derived=("c_gamma", "decay_product", "k"))


def afxtsmc_params(config: AFxTSMCConfig) -> AFxTSMCParams:
    """The record of ``config`` for the laws."""
    return as_record(AFxTSMCParams, config, c_gamma=config.c_gamma,
                     decay_product=config.decay_reading == "product",
                     k=(1.0 / config.kappa1) ** (1.0 / config.rho1))


# The rows of the compiled step's ``out``, named as the numpy path's internals.
_COMPILED_INTERNALS = ("torque", "s", "upsilon", "gain", "d_hat", "u_eq", "u_r")


class AFxTSMC(ControllerPolicy):
    """A4. The laws are ``controllers.laws.tosmo_advance`` (Observer 3),
    ``afxtsmc_law`` and ``afxtsmc_adapt`` (eq. 19). With a numba-backed nominal model
    (``nominal_model.backend == "numba"``) each call runs as one compiled step
    (``controllers.laws.afxtsmc_step``) that calls the same law functions;
    ``FARA_GYM_BACKEND=numpy`` forces the numpy reference."""

    config_class = AFxTSMCConfig

    def __init__(self, nominal_model, dt, torque_limit, config: AFxTSMCConfig | None = None):
        super().__init__(nominal_model, dt, torque_limit, config)
        self.observer = TOSMO(self.dt, self.config.observer)
        self.params = afxtsmc_params(self.config)
        self._structs = (as_struct(self.params), as_struct(self.observer.params))  # compiled step's copy

    def _compute_torque(self, obs, reset):
        if not self._compiled:
            return super()._compute_torque(obs, reset)
        o = self.observer
        out = np.empty((7, obs.shape[0], 3))
        afxtsmc_step(obs, reset, *self._model_args, *self._structs, self.dt,
                     o.v1, o.v2, o.d_hat, o.q_prev, o.qd_prev, o.w_prev, o.h_prev, self.theta, out)
        self.internals = dict(zip(_COMPILED_INTERNALS, out))  # views of out's rows
        return out[0]

    def _allocate(self, n):
        self.theta = np.full((n, 3), self.config.theta0)
        self.observer.allocate(n)

    def _reset(self, mask, m):
        self.theta[mask] = self.config.theta0

    def _control(self, m: StepModel, reset):
        d_hat = self.observer.step(m, reset)
        s, upsilon, s_gain, a_eq, a_r = afxtsmc_law(m.e1, m.e2, m.qdd_ref, d_hat, self.theta, self.params)
        u_eq = m.torque(a_eq)
        u_r = (m.w @ a_r[..., None])[..., 0]
        tau = u_eq + u_r
        self.internals = {"s": s, "upsilon": upsilon, "gain": self.theta.copy(),
                          "d_hat": d_hat.copy(), "u_eq": u_eq, "u_r": u_r, "torque": tau}
        # Eq. 19, applied after the torque of this step used the current θ̂.
        self.theta = afxtsmc_adapt(self.theta, s, s_gain, self.params, self.dt)
        return tau
