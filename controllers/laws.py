"""Each control law written once: pure functions that numpy runs and numba compiles.

Every function here is ``(state, inputs, params) -> new state / outputs`` on arrays of any
shape ``(..., 3)`` (one row per environment, one column per joint), with no side effect.
The numpy path of the controllers calls them as plain Python on ``(n_envs, 3)`` arrays
(the numerical reference); with numba installed they are also marked jitable
(``numba.extending.register_jitable``, inlined), so the compiled A4 step at the bottom of
this file calls *the same functions*, one element (environment, joint) at a time. Only
the batch loop over the nominal model (``fara_gym.kernels``: Ŵ, ĥ by the 13-term basis,
Ŵ⁻¹ by cofactors) and the 3×3 products are compiled separately; they differ from
numpy's by floating-point reordering only (bounded in ``tests/controllers/test_controllers_kernel.py``).

Parameters are passed as a record (a ``typing.NamedTuple`` class made by ``record_type``
from a config dataclass's fields, plus named derived values; the compiled step gets the
same record as a structured array, ``as_struct``), never as positions in a vector.
Observation fields are read through offsets derived from ``fara_gym.spaces.OBS``.

The compiled A4 step lives in this file on purpose: numba's on-disk cache is keyed on the
source file of the compiled function, so an edit of any law below also invalidates it.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from fara_gym.kernels import clip_unit, dynamics_one, jitable, njit, select, solve3_one
from fara_gym.spaces import OBS


# ---------------------------------------------------------------------- parameter records
def record_type(config_class: type, name: str, derived: tuple[str, ...] = ()) -> type:
    """A ``NamedTuple`` class with the numeric fields of ``config_class`` (a dataclass;
    fields typed ``float`` or ``int``), in declaration order, followed by ``derived``.

    A law reads ``p.kappa1`` in both paths (a NamedTuple in numpy, the ``as_struct`` record
    in compiled code), so nothing is packed by position. The class is
    built from the dataclass, so a new config field reaches the laws without retyping.
    Bind the result to ``name`` in the config's module.
    """
    numeric = tuple(f.name for f in fields(config_class) if f.type in ("float", "int", float, int))
    cls = NamedTuple(name, [(n, float) for n in numeric] + [(n, Any) for n in derived])
    # Importable as <config's module>.<name> (the caller binds it there), so that numba's
    # cache and pickle can find the class by reference.
    cls.__module__ = config_class.__module__
    return cls


def as_record(record: type, config: Any, **derived: Any) -> Any:
    """An instance of ``record`` from ``config``'s fields (as floats) and the ``derived`` values."""
    own = {n: float(getattr(config, n)) for n in record._fields if n not in derived}
    return record(**own, **derived)


def as_struct(record: Any) -> NDArray:
    """``record`` as a one-element structured array with the same field names, for the
    compiled step: numba reads its fields by name as fast as a vector, while a NamedTuple
    argument would cost a type inference of every field at each call. A ``np.recarray``
    view (numba types it as the plain array): its element reads fields by attribute in
    Python too, so the same step functions run with ``NUMBA_DISABLE_JIT=1``."""
    dtype = [(n, np.bool_ if isinstance(v, (bool, np.bool_)) else np.float64)
             for n, v in zip(record._fields, record)]
    return np.array([tuple(record)], dtype=dtype).view(np.recarray)


# ---------------------------------------------------------------------- primitives
@jitable
def spow(x, a):
    """[x]^a = |x|^a · sign(x), with sign(0) = 0 (so [0]^0 = 0)."""
    return np.abs(x) ** a * np.sign(x)


@jitable
def floored_abs(x, floor):
    """max(|x|, floor): keeps negative powers of |x| finite (the guard of A1 and A4)."""
    return np.maximum(np.abs(x), floor)


# ---------------------------------------------------------------------- observers
@jitable
def tosmo_advance(q_prev, v1, v2, d_hat, nominal, g, dt):
    """One explicit-Euler step of the third-order sliding-mode observer (eq. 7; ϱ = 0:
    Observer 1, eq. 29; the paper's ϱ = 25: Observer 3), with v̄1 = p − v̂1:

        v̂̇1 = π1 [v̄1]^(2/3) + ϱ v̄1 + v̂2
        v̂̇2 = Z u + B + π2 [v̄1]^(1/3) + ϱ (v̂̇1 − v̂2) + D̂
        D̂̇  = π3 sign(v̄1)

    Args: q_prev: positions measured at the previous step (..., 3) [rad]; v1, v2, d_hat:
    the estimates v̂1 [rad], v̂2 [rad/s], D̂ [rad/s²] (..., 3); nominal: Z u + B of the
    previous step (..., 3) [rad/s²]; g: record with pi1, pi2, pi3, rho; dt [s].
    Returns the new (v1, v2, d_hat).
    """
    err = q_prev - v1
    v1_dot = g.pi1 * spow(err, 2.0 / 3.0) + g.rho * err + v2
    v2_dot = nominal + g.pi2 * spow(err, 1.0 / 3.0) + g.rho * (v1_dot - v2) + d_hat
    d_dot = g.pi3 * np.sign(err)
    return v1 + dt * v1_dot, v2 + dt * v2_dot, d_hat + dt * d_dot


@jitable
def fxtdo_advance(q_prev, qd_prev, v2, d_hat, nominal, g, dt):
    """One explicit-Euler step of the fixed-time disturbance observer (Observer 2, eq. 30),
    v̄2 = ṗ − v̂2:

        v̂̇2 = Z u + B + D̂ + ξ1 Ψ1(v̄2),  D̂̇ = ξ2 Ψ2(v̄2)
        Ψ1(x) = [x]^(1/2) + γ [x]^(3/2),  Ψ2(x) = ½ [x]^0 + 2γ x + (3/2) γ² [x]^2

    Args as ``tosmo_advance``, plus qd_prev (..., 3) [rad/s]; g: record with xi1, xi2,
    gamma. Returns (v1, v2, d_hat); v1 = q_prev + dt·qd_prev is not part of eq. 30, it
    keeps the observers' outputs uniform.
    """
    err = qd_prev - v2
    psi1 = spow(err, 0.5) + g.gamma * spow(err, 1.5)
    psi2 = 0.5 * np.sign(err) + 2.0 * g.gamma * err + 1.5 * g.gamma**2 * spow(err, 2.0)
    return q_prev + dt * qd_prev, v2 + dt * (nominal + d_hat + g.xi1 * psi1), d_hat + dt * g.xi2 * psi2


# ---------------------------------------------------------------------- A1, A2, A3, CT, SMC
# Each returns accelerations (rad/s²): u = ĥ + Ŵ a_eq + Ŵ a_r for the model-based laws. The
# numpy path applies Ŵ with numpy's matmul, the compiled steps below with a 3×3 loop.
@jitable
def ftsmc_law(e1, e2, qdd_ref, p):
    """A1 (FTSMC, eq. 31): s = ė1 + α1 e1 + γ1 [e1]^ω1,
    a_eq = p̈_d − (α1 + γ1 ω1 max(|e1|, e_floor)^(ω1−1)) ė1, a_r = −(Λ1 s + κ1 sign(s)).
    Args (..., 3): e1 [rad], e2 [rad/s], qdd_ref [rad/s²]; p: ``FTSMCParams``. Returns (s, a_eq, a_r)."""
    s = e2 + p.alpha1 * e1 + p.gamma1 * spow(e1, p.omega1)
    damping = p.alpha1 + p.gamma1 * p.omega1 * floored_abs(e1, p.e_floor) ** (p.omega1 - 1.0)
    a_eq = qdd_ref - damping * e2
    a_r = -(p.lambda1 * s + p.kappa1 * np.sign(s))
    return s, a_eq, a_r


@jitable
def ntsmc_law(e1, e2, qdd_ref, p):
    """A2 (NTSMC, eq. 32), r = j/l: F = (1 + e1²)^r arctan(e1), s = F + ϖ2 [ė1]^r,
    a_eq = p̈_d − (l/(ϖ2 j)) F'(e1) [ė1]^(2−r), a_r = −(Λ2 s + κ2 sign(s)).
    Args as ``ftsmc_law``; p: ``NTSMCParams``. Returns (s, a_eq, a_r)."""
    r = p.j / p.l
    f = (1.0 + e1**2) ** r * np.arctan(e1)
    f_prime = (1.0 + e1**2) ** (r - 1.0) * (1.0 + 2.0 * r * e1 * np.arctan(e1))
    s = f + p.varpi2 * spow(e2, r)
    a_eq = qdd_ref - (p.l / (p.varpi2 * p.j)) * f_prime * spow(e2, 2.0 - r)
    a_r = -(p.lambda2 * s + p.kappa2 * np.sign(s))
    return s, a_eq, a_r


@jitable
def computed_torque_law(e1, e2, qdd_ref, p):
    """CT: a = p̈_d − K_d ė1 − K_p e1 (..., 3) [rad/s²]; p: ``ComputedTorqueParams``."""
    return qdd_ref - p.kd * e2 - p.kp * e1


@jitable
def smc_law(e1, e2, qdd_ref, p):
    """Example 1's SMC: s = ė1 + c e1, a = p̈_d − c ė1 − k sat(s/φ) (or k sign(s) when
    ``p.saturation`` is false). Args as ``ftsmc_law``; p: ``SMCParams``. Returns (s, a)."""
    s = e2 + p.c * e1
    if p.saturation:
        switch = clip_unit(s / p.boundary_layer)
    else:
        switch = np.sign(s)
    return s, qdd_ref - p.c * e2 - p.k * switch


@jitable
def atdc_surface(e, ed, integral, p):
    """A3's s = ė + K_d e + K_p ∫e dt, with its own sign convention e = p_d − p (..., 3)."""
    return ed + p.kd * e + p.kp * integral


@jitable
def atdc_decay_rate(abs_s, p):
    """Rate [1/s] of A3's decay branch (eq. 35): |s|/(ι ρ) (``"proportional"``) or 1/α.
    ``abs_s * 0.0 + 1/α`` is 1/α exactly for finite |s|, in the shape of |s|."""
    if p.decay_proportional:
        return abs_s / (p.iota * p.rho)
    return abs_s * 0.0 + 1.0 / p.alpha


@jitable
def atdc_growth(gain, abs_s, p, dt):
    """K̂ after one explicit step of A3's growth branch K̇ = |s|/α."""
    return gain + dt * abs_s / p.alpha


@jitable
def atdc_adapt(gain, abs_s, big, p, dt):
    """Eq. 35: growth where ``big`` (‖s‖ ≥ ρ, (..., 1) or scalar), else the decay branch
    integrated exactly (K ← K·exp(−rate·dt)); both branches evaluated, then selected."""
    return select(big, atdc_growth(gain, abs_s, p, dt),
                  gain * np.exp(-atdc_decay_rate(abs_s, p) * dt))


@jitable
def atdc_adapt_one(gain, abs_s, big, p, dt):
    """``atdc_adapt`` for one element, evaluating only the branch it takes."""
    if big:
        return atdc_growth(gain, abs_s, p, dt)
    return gain * np.exp(-atdc_decay_rate(abs_s, p) * dt)


@jitable
def atdc_law(e, ed, s, gain, qdd_ref, p):
    """A3's torques apart from the time-delay estimate N̂ (..., 3) [N·m]:
    u_eq − N̂ = W̄ (p̈_d + K_d ė + K_p e), u_r = W̄ (Λ3 s + K̂ sign(s))."""
    return p.w_bar * (qdd_ref + p.kd * ed + p.kp * e), p.w_bar * (p.lambda3 * s + gain * np.sign(s))


# ---------------------------------------------------------------------- A4 (AFxTSMC)
@jitable
def afxtsmc_law(e1, e2, qdd_ref, d_hat, theta, p):
    """A4's sliding function (eq. 11) and control law in acceleration units.

    Υ = ψ1 [e1]^μ1 + ė1, s = e1 + k [Υ]^(1/ρ1) with k = (1/κ1)^(1/ρ1) (``p.k``);
    a_eq = p̈_d − ψ1 μ1 |e1|^(μ1−1) ė1 − D̂ − S⁻¹ ė1 and
    a_r = −(κ2 Γ [s]^ρ2 + θ̂ sign(s)), so that u = ĥ + Ŵ a_eq + Ŵ a_r.

    Args: e1 [rad], e2 [rad/s], qdd_ref [rad/s²], d_hat [rad/s²], theta (θ̂) [rad/s²],
    all (..., 3); p: the A4 record (``controllers.afxtsmc.AFxTSMCParams``).
    Returns (s, Υ, S, a_eq, a_r), each (..., 3); S (the diagonal of S) feeds eq. 19.
    """
    k = p.k
    upsilon = p.psi1 * spow(e1, p.mu1) + e2
    s = e1 + k * spow(upsilon, 1.0 / p.rho1)
    ups = floored_abs(upsilon, p.upsilon_floor)
    s_gain = k / p.rho1 * ups ** (1.0 / p.rho1 - 1.0)  # S_i
    s_inv = p.rho1 / k * ups ** (1.0 - 1.0 / p.rho1)  # S_i⁻¹
    a_eq = qdd_ref - p.psi1 * p.mu1 * np.abs(e1) ** (p.mu1 - 1.0) * e2 - d_hat - s_inv * e2
    gamma = 1.0 + p.c_gamma * np.abs(s) ** (2.0 * (1.0 - p.rho2))
    a_r = -(p.kappa2 * gamma * spow(s, p.rho2) + theta * np.sign(s))
    return s, upsilon, s_gain, a_eq, a_r


@jitable
def afxtsmc_growth(theta, abs_s, s_gain, p):
    """θ̇ of eq. 19's growth branch (|s| ≥ ρ_res): S (|s| + sign·κ3 [θ̂ − θ̄]^ρ3)/λ [rad/s³]."""
    return s_gain * (abs_s + p.kappa3_sign * p.kappa3 * spow(theta - p.theta_bar, p.rho3)) / p.lam


@jitable
def afxtsmc_decay_rate(abs_s, p):
    """Rate [1/s] of eq. 19's decay branch θ̇ = −rate·θ (|s| < ρ_res): (ρ_res |s| +
    β e^(−|s|))/λ as printed (``p.decay_product``), or ((ρ_res − |s|) + β e^(−|s|))/λ."""
    if p.decay_product:
        return (p.rho_res * abs_s + p.beta * np.exp(-abs_s)) / p.lam
    return ((p.rho_res - abs_s) + p.beta * np.exp(-abs_s)) / p.lam


@jitable
def afxtsmc_adapt(theta, s, s_gain, p, dt):
    """Eq. 19: θ̂ of the next step from this step's s and S (all (..., 3)), one explicit
    step of the growth branch where |s| ≥ ρ_res, else the decay branch integrated exactly
    (θ ← θ·exp(−rate·dt)), so θ keeps its sign."""
    abs_s = np.abs(s)
    return select(abs_s >= p.rho_res, theta + dt * afxtsmc_growth(theta, abs_s, s_gain, p),
                  theta * np.exp(-afxtsmc_decay_rate(abs_s, p) * dt))


@jitable
def afxtsmc_adapt_one(theta, s, s_gain, p, dt):
    """``afxtsmc_adapt`` for one element, evaluating only the branch it takes (the compiled
    step's form: the other branch's pow and exp would cost ~30% of the step at large
    batches). Same laws; the kernel tests compare the two on both branches."""
    abs_s = abs(s)
    if abs_s >= p.rho_res:
        return theta + dt * afxtsmc_growth(theta, abs_s, s_gain, p)
    return theta * np.exp(-afxtsmc_decay_rate(abs_s, p) * dt)


# Observation offsets for the compiled step (numba freezes module-level ints at compile time).
_Q, _QD, _Q_REF, _QD_REF = OBS.q.start, OBS.qd.start, OBS.q_ref.start, OBS.qd_ref.start
_QDD_REF, _TORQUE = OBS.qdd_ref.start, OBS.torque.start


@njit
def afxtsmc_step(obs, reset, cw, cg, scale, p_struct, g_struct, dt, v1, v2, d_hat, q_prev, qd_prev,
                 w_prev, h_prev, theta, out):  # pragma: no cover - compiled
    """A4's whole step for a batch, compiled: Observer 3, the law and eq. 19.

    The same sequence as the numpy path (``ControllerPolicy._compute_torque`` →
    ``TOSMO.step`` → ``AFxTSMC._control``), calling the same law functions, here one
    element (environment b, joint i) at a time so that no temporary array is allocated;
    only the nominal model (``fara_gym.kernels``) and the 3×3 products are loops of their own.

    Args: obs (n, 19); reset (n,) bool; cw, cg, scale: the nominal model's
    ``basis_coefficients`` and ``scale``; p_struct, g_struct: ``as_struct`` of the
    ``AFxTSMCParams`` and ``TOSMOParams`` records; dt [s];
    v1 … h_prev: the observer's public state, theta (n, 3): A4's θ̂ — all updated in
    place; out (7, n, 3): τ, s, Υ, θ̂ used, D̂, u_eq, u_r.
    """
    p, g = p_struct[0], g_struct[0]
    w, h, nominal = np.empty((3, 3)), np.empty(3), np.empty(3)
    s_gain, a_eq, a_r = np.empty(3), np.empty(3), np.empty(3)
    for b in range(obs.shape[0]):
        q = obs[b, _Q:_Q + 3]
        qd = obs[b, _QD:_QD + 3]
        tau_prev = obs[b, _TORQUE:_TORQUE + 3]
        dynamics_one(q, qd, cw, cg, scale, w, h)
        solve3_one(w_prev[b], tau_prev[0] - h_prev[b, 0], tau_prev[1] - h_prev[b, 1],
                   tau_prev[2] - h_prev[b, 2], nominal)
        for i in range(3):
            if reset[b]:
                theta[b, i] = p.theta0
            # Observer 3: advance from the previous step, then re-initialise a new episode.
            v1[b, i], v2[b, i], d_hat[b, i] = tosmo_advance(q_prev[b, i], v1[b, i], v2[b, i],
                                                            d_hat[b, i], nominal[i], g, dt)
            if reset[b]:
                v1[b, i], v2[b, i], d_hat[b, i] = q[i], qd[i], 0.0
            q_prev[b, i], qd_prev[b, i], h_prev[b, i] = q[i], qd[i], h[i]
            for j in range(3):
                w_prev[b, i, j] = w[i, j]
        for i in range(3):
            e1 = q[i] - obs[b, _Q_REF + i]
            e2 = qd[i] - obs[b, _QD_REF + i]
            s, upsilon, s_gain[i], a_eq[i], a_r[i] = afxtsmc_law(
                e1, e2, obs[b, _QDD_REF + i], d_hat[b, i], theta[b, i], p)
            out[1, b, i], out[2, b, i], out[3, b, i], out[4, b, i] = s, upsilon, theta[b, i], d_hat[b, i]
        for i in range(3):
            ue = h[i]
            ur = 0.0
            for j in range(3):
                ue += w[i, j] * a_eq[j]
                ur += w[i, j] * a_r[j]
            out[0, b, i], out[5, b, i], out[6, b, i] = ue + ur, ue, ur
        # Eq. 19, after the torque used the current θ̂.
        for i in range(3):
            theta[b, i] = afxtsmc_adapt_one(theta[b, i], out[1, b, i], s_gain[i], p, dt)


# ---------------------------------------------------------------------- compiled steps of A1–A3, CT, SMC
# Same structure as ``afxtsmc_step``: the nominal model of each environment, then the law
# functions above one element at a time, then the 3×3 products. Each writes the controller's
# internals into ``out`` (k, n, 3) in the order its class documents.
@njit
def _row_times(w, a, i):  # pragma: no cover - compiled
    """(Ŵ a)_i for a 3×3 Ŵ and a (3,), summed left to right as every compiled step does."""
    return w[i, 0] * a[0] + w[i, 1] * a[1] + w[i, 2] * a[2]


@njit
def _model_torques(w, h, a_eq, a_r, out, b, k_eq, k_r, k_tau):  # pragma: no cover - compiled
    """out[k_eq] = ĥ + Ŵ a_eq, out[k_r] = Ŵ a_r, out[k_tau] = their sum, for environment b."""
    for i in range(3):
        ue = h[i] + _row_times(w, a_eq, i)
        ur = _row_times(w, a_r, i)
        out[k_eq, b, i], out[k_r, b, i], out[k_tau, b, i] = ue, ur, ue + ur


@njit
def _sliding_inputs(obs):  # pragma: no cover - compiled
    """The tracking errors of a batch, obs (n, 19) -> e1 [rad], e2 [rad/s], p̈_d [rad/s²],
    flat (3n,) joint-fastest, and three empty (3n,) outputs for a law's s, a_eq, a_r."""
    n = obs.shape[0]
    e1, e2, qdd_ref = np.empty(3 * n), np.empty(3 * n), np.empty(3 * n)
    for b in range(n):
        for i in range(3):
            k = 3 * b + i
            e1[k] = obs[b, _Q + i] - obs[b, _Q_REF + i]
            e2[k] = obs[b, _QD + i] - obs[b, _QD_REF + i]
            qdd_ref[k] = obs[b, _QDD_REF + i]
    return e1, e2, qdd_ref, np.empty(3 * n), np.empty(3 * n), np.empty(3 * n)


@njit
def _sliding_outputs(obs, cw, cg, scale, s, a_eq, a_r, out):  # pragma: no cover - compiled
    """A1's and A2's common tail: out (4, n, 3) = s, u_eq = ĥ + Ŵ a_eq, u_r = Ŵ a_r, τ,
    from the flat (3n,) law outputs and the nominal model of each environment."""
    w, h = np.empty((3, 3)), np.empty(3)
    for b in range(obs.shape[0]):
        dynamics_one(obs[b, _Q:_Q + 3], obs[b, _QD:_QD + 3], cw, cg, scale, w, h)
        for i in range(3):
            out[0, b, i] = s[3 * b + i]
        _model_torques(w, h, a_eq[3 * b:3 * b + 3], a_r[3 * b:3 * b + 3], out, b, 1, 2, 3)


# A1 and A2 differ only in their law; everything else is the two helpers above (a factory
# of compiled closures would say it once more, but numba's cache does not hold closures:
# measured, every new process recompiled them).
@njit
def ftsmc_step(obs, cw, cg, scale, p_struct, out):  # pragma: no cover - compiled
    """A1 for a batch: obs (n, 19); out (4, n, 3): s, u_eq, u_r, τ."""
    e1, e2, qdd_ref, s, a_eq, a_r = _sliding_inputs(obs)
    for k in range(e1.size):
        s[k], a_eq[k], a_r[k] = ftsmc_law(e1[k], e2[k], qdd_ref[k], p_struct[0])
    _sliding_outputs(obs, cw, cg, scale, s, a_eq, a_r, out)


@njit
def ntsmc_step(obs, cw, cg, scale, p_struct, out):  # pragma: no cover - compiled
    """A2 for a batch: obs (n, 19); out (4, n, 3): s, u_eq, u_r, τ."""
    e1, e2, qdd_ref, s, a_eq, a_r = _sliding_inputs(obs)
    for k in range(e1.size):
        s[k], a_eq[k], a_r[k] = ntsmc_law(e1[k], e2[k], qdd_ref[k], p_struct[0])
    _sliding_outputs(obs, cw, cg, scale, s, a_eq, a_r, out)


@njit
def computed_torque_step(obs, cw, cg, scale, p_struct, out):  # pragma: no cover - compiled
    """CT for a batch: obs (n, 19); out (1, n, 3): τ."""
    p = p_struct[0]
    w, h, a = np.empty((3, 3)), np.empty(3), np.empty(3)
    for b in range(obs.shape[0]):
        dynamics_one(obs[b, _Q:_Q + 3], obs[b, _QD:_QD + 3], cw, cg, scale, w, h)
        for i in range(3):
            a[i] = computed_torque_law(obs[b, _Q + i] - obs[b, _Q_REF + i],
                                       obs[b, _QD + i] - obs[b, _QD_REF + i], obs[b, _QDD_REF + i], p)
        for i in range(3):
            out[0, b, i] = h[i] + _row_times(w, a, i)


@njit
def atdc_step(obs, reset, cw, cg, scale, p_struct, dt, integral, gain, qd_prev, started,
              out):  # pragma: no cover - compiled
    """A3 for a batch: obs (n, 19), reset (n,) bool; the state integral, gain, qd_prev
    (n, 3) and started (n,) bool updated in place; out (6, n, 3): s, K̂ (after this step's
    update), u_eq, u_r, τ, N̂. The nominal model is evaluated only where N̂ needs ĥ (an
    episode's first step)."""
    p = p_struct[0]
    w, h = np.empty((3, 3)), np.empty(3)
    for b in range(obs.shape[0]):
        if reset[b]:
            started[b] = False
            for i in range(3):
                integral[b, i], gain[b, i] = 0.0, p.k0
        if not started[b]:
            dynamics_one(obs[b, _Q:_Q + 3], obs[b, _QD:_QD + 3], cw, cg, scale, w, h)
        norm2 = 0.0
        for i in range(3):
            e = -(obs[b, _Q + i] - obs[b, _Q_REF + i])
            ed = -(obs[b, _QD + i] - obs[b, _QD_REF + i])
            integral[b, i] = integral[b, i] + dt * e
            s = atdc_surface(e, ed, integral[b, i], p)
            out[0, b, i] = s
            norm2 += s * s
        big = np.sqrt(norm2) >= p.rho
        for i in range(3):
            e = -(obs[b, _Q + i] - obs[b, _Q_REF + i])
            ed = -(obs[b, _QD + i] - obs[b, _QD_REF + i])
            qd = obs[b, _QD + i]
            s = out[0, b, i]
            if started[b]:
                n_hat = obs[b, _TORQUE + i] - p.w_bar * ((qd - qd_prev[b, i]) / dt)
            else:
                n_hat = h[i]
            gain[b, i] = atdc_adapt_one(gain[b, i], abs(s), big, p, dt)
            a_eq, u_r = atdc_law(e, ed, s, gain[b, i], obs[b, _QDD_REF + i], p)
            u_eq = n_hat + a_eq
            out[1, b, i], out[2, b, i], out[3, b, i] = gain[b, i], u_eq, u_r
            out[4, b, i], out[5, b, i] = u_eq + u_r, n_hat
            qd_prev[b, i] = qd
        started[b] = True


@njit
def smc_step(obs, reset, cw, cg, scale, p_struct, kinds, tosmo_structs, fxtdo_structs, dt,
             v1, v2, d_hat, q_prev, qd_prev, w_prev, h_prev, out):  # pragma: no cover - compiled
    """Example 1's SMC with its observers, for a batch: obs (n, 19), reset (n,) bool.
    kinds (k,): 0 = a TOSMO (gains ``tosmo_structs[j]``), 1 = the FxTDO
    (``fxtdo_structs[j]``); the observers' public state v1, v2, d_hat, q_prev, qd_prev
    (k, n, 3), w_prev (k, n, 3, 3), h_prev (k, n, 3) updated in place, as
    ``_Observer.step`` does; out (2 + k, n, 3): s, τ, then D̂ of each observer."""
    p = p_struct[0]
    w, h, a, nominal = np.empty((3, 3)), np.empty(3), np.empty(3), np.empty(3)
    k_obs = kinds.shape[0]
    for b in range(obs.shape[0]):
        q = obs[b, _Q:_Q + 3]
        qd = obs[b, _QD:_QD + 3]
        dynamics_one(q, qd, cw, cg, scale, w, h)
        if k_obs > 0:
            # One solve for Ŵ⁻¹(u − ĥ) of the previous step, shared by every observer.
            solve3_one(w_prev[0, b], obs[b, _TORQUE] - h_prev[0, b, 0],
                       obs[b, _TORQUE + 1] - h_prev[0, b, 1], obs[b, _TORQUE + 2] - h_prev[0, b, 2],
                       nominal)
        for j in range(k_obs):
            for i in range(3):
                if kinds[j] == 0:
                    v1[j, b, i], v2[j, b, i], d_hat[j, b, i] = tosmo_advance(
                        q_prev[j, b, i], v1[j, b, i], v2[j, b, i], d_hat[j, b, i], nominal[i],
                        tosmo_structs[j], dt)
                else:
                    v1[j, b, i], v2[j, b, i], d_hat[j, b, i] = fxtdo_advance(
                        q_prev[j, b, i], qd_prev[j, b, i], v2[j, b, i], d_hat[j, b, i], nominal[i],
                        fxtdo_structs[j], dt)
                if reset[b]:
                    v1[j, b, i], v2[j, b, i], d_hat[j, b, i] = q[i], qd[i], 0.0
                q_prev[j, b, i], qd_prev[j, b, i], h_prev[j, b, i] = q[i], qd[i], h[i]
                for m in range(3):
                    w_prev[j, b, i, m] = w[i, m]
                out[2 + j, b, i] = d_hat[j, b, i]
        for i in range(3):
            out[0, b, i], a[i] = smc_law(q[i] - obs[b, _Q_REF + i], qd[i] - obs[b, _QD_REF + i],
                                         obs[b, _QDD_REF + i], p)
        for i in range(3):
            out[1, b, i] = h[i] + _row_times(w, a, i)


__all__ = ["record_type", "as_record", "spow", "floored_abs", "select", "tosmo_advance", "fxtdo_advance",
           "afxtsmc_law", "afxtsmc_growth", "afxtsmc_decay_rate", "afxtsmc_adapt",
           "afxtsmc_adapt_one", "afxtsmc_step", "ftsmc_law", "ntsmc_law", "computed_torque_law",
           "clip_unit", "smc_law", "atdc_surface", "atdc_decay_rate", "atdc_growth", "atdc_adapt",
           "atdc_adapt_one", "atdc_law", "ftsmc_step", "ntsmc_step", "computed_torque_step",
           "atdc_step", "smc_step"]
