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

from fara_gym.kernels import HAVE_NUMBA, dynamics_one, njit, solve3_one
from fara_gym.spaces import OBS

if HAVE_NUMBA:  # pragma: no cover - depends on the install
    from numba import types as _nb_types
    from numba.extending import overload as _overload
    from numba.extending import register_jitable

    def jitable(fn):
        """Plain Python for numpy; inlined into the compiled step, where it runs per element
        (inlined, the loop-invariant parameter arithmetic is hoisted out of the loop)."""
        return register_jitable(inline="always")(fn)
else:  # pragma: no cover
    def jitable(fn):
        return fn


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
    argument would cost a type inference of every field at each call."""
    dtype = [(n, np.bool_ if isinstance(v, (bool, np.bool_)) else np.float64)
             for n, v in zip(record._fields, record)]
    return np.array([tuple(record)], dtype=dtype)


# ---------------------------------------------------------------------- primitives
@jitable
def spow(x, a):
    """[x]^a = |x|^a · sign(x), with sign(0) = 0 (so [0]^0 = 0)."""
    return np.abs(x) ** a * np.sign(x)


@jitable
def floored_abs(x, floor):
    """max(|x|, floor): keeps negative powers of |x| finite (the guard of A1 and A4)."""
    return np.maximum(np.abs(x), floor)


def select(cond, a, b):
    """``np.where(cond, a, b)``: the element-wise choice of a branch. Compiled code calls
    the laws one element at a time (no temporary arrays), where numba's ``np.where`` of
    scalars would return a 0-d array, so its compiled form picks the scalar directly."""
    return np.where(cond, a, b)


if HAVE_NUMBA:  # pragma: no cover - compiled
    @_overload(select)
    def _select_compiled(cond, a, b):
        if isinstance(cond, _nb_types.Boolean):
            return lambda cond, a, b: a if cond else b
        return lambda cond, a, b: np.where(cond, a, b)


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
    phi, d2, d3 = np.empty(13), np.empty(13), np.empty(13)
    w, h, nominal = np.empty((3, 3)), np.empty(3), np.empty(3)
    s_gain, a_eq, a_r = np.empty(3), np.empty(3), np.empty(3)
    for b in range(obs.shape[0]):
        q = obs[b, _Q:_Q + 3]
        qd = obs[b, _QD:_QD + 3]
        tau_prev = obs[b, _TORQUE:_TORQUE + 3]
        dynamics_one(q, qd, cw, cg, scale, phi, d2, d3, w, h)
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


__all__ = ["record_type", "as_record", "spow", "floored_abs", "select", "tosmo_advance", "fxtdo_advance",
           "afxtsmc_law", "afxtsmc_growth", "afxtsmc_decay_rate", "afxtsmc_adapt",
           "afxtsmc_adapt_one", "afxtsmc_step"]
