"""The env's per-arm laws, written once: pure functions that numpy runs and numba compiles.

Each law (the action clip, friction, τ_d(t), the 13-term basis, W and h, the 3×3 solve,
the lumped disturbance D, divergence, reward, the observation) is a function of values
that may be scalars or arrays. With numba they are also jitable (inlined): the compiled
kernels below call them one arm (and joint) at a time; the numpy path calls *the same
functions* once on whole batches. Element-wise laws take (n, 3) arrays or scalars;
cross-joint laws index their arguments field first (``q[1]``, ``w[4]``), so numpy passes
transposed views (``state.T``: a column) and the compiled kernels one arm's row (a
scalar). A few primitives (``select``, ``clip_unit``, ``sign``, ``copy_where``,
``basis_rows``/``row_entry``, ``lumped_disturbance``) have a scalar compiled form and an
array numpy form, and decide nothing else.
"""

from __future__ import annotations

import math
import os

import numpy as np

from fara_gym.cache import numba_cache_dir
from fara_gym.spaces import OBS

BACKENDS = ("auto", "numpy", "numba")

try:  # pragma: no cover - depends on the install
    import numba
    from numba import types as _nb_types
    from numba.extending import overload as _overload
    from numba.extending import register_jitable

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    numba = None
    HAVE_NUMBA = False


def backend() -> str:
    """``"numba"`` or ``"numpy"``, from ``FARA_GYM_BACKEND`` (auto: numba if installed)."""
    choice = os.environ.get("FARA_GYM_BACKEND", "auto")
    if choice not in BACKENDS:
        raise ValueError(f"FARA_GYM_BACKEND must be one of {BACKENDS}, got {choice!r}")
    if choice == "numba" and not HAVE_NUMBA:
        raise ValueError("FARA_GYM_BACKEND=numba but numba is not installed (pip install '.[fast]')")
    if choice == "auto":
        return "numba" if HAVE_NUMBA else "numpy"
    return choice


def njit(fn):
    """``numba.njit(cache=True)`` when numba is installed; the plain function otherwise
    (only ever called through ``backend() == "numba"`` then, so never slow by surprise).

    The cache goes to ``fara_gym.cache.numba_cache_dir()`` (a per-user folder, never the
    installed package; no cache if it is unwritable). numba fixes a function's cache
    location when it is decorated, from ``numba.config.CACHE_DIR``; it is set only for
    that moment, so the user's own numba functions keep their own cache settings.
    """
    if not HAVE_NUMBA:
        return fn
    where = numba_cache_dir()
    if where is None:
        return numba.njit(cache=False, nogil=True)(fn)
    saved = numba.config.CACHE_DIR
    numba.config.CACHE_DIR = str(where)
    try:
        return numba.njit(cache=True, nogil=True)(fn)
    finally:
        numba.config.CACHE_DIR = saved


if HAVE_NUMBA:  # pragma: no cover - depends on the install
    def jitable(fn):
        """Plain Python for numpy; inlined into the compiled kernels, where it runs on
        scalars (inlined, loop-invariant arithmetic is hoisted out of the loops)."""
        return register_jitable(inline="always")(fn)

    def law(fn):
        """Plain Python for numpy; a compiled function of its own for the kernels (not
        inlined into numba's IR, which would multiply their compile time)."""
        return register_jitable(fn)
else:  # pragma: no cover
    def jitable(fn):
        return fn

    law = jitable


# ---------------------------------------------------------------------- primitives
def select(cond, a, b):
    """``np.where(cond, a, b)``: the element-wise choice of a branch. Compiled code calls
    the laws one element at a time, where numba's ``np.where`` of scalars would return a
    0-d array, so its compiled form picks the scalar directly."""
    return np.where(cond, a, b)


def clip_unit(x):
    """``np.clip(x, -1, 1)``; compiled, the scalar form (numba's np.clip takes arrays only)."""
    return np.clip(x, -1.0, 1.0)


def sign(x):
    """``np.sign`` (sign(±0) = +0, sign(NaN) = NaN); compiled, its scalar form (numba's
    np.sign keeps -0)."""
    return np.sign(x)


def basis_rows(phi, c):
    """The basis φ (13 values) against coefficients ``c`` (13, k, …): an object whose
    ``row_entry(·, i)`` is Σ_m φ_m c[m, i]. numpy: the (k, …) products of one einsum;
    compiled: the pair itself, each entry summed on demand (no array allocated)."""
    return np.einsum("m...,mk...->k...", np.stack(np.broadcast_arrays(*phi)), c)


def copy_where(cond, dst, at, src, start, count):
    """``dst[at:at + count] = src[start:start + count]`` where ``cond`` (numpy: per column
    of field-first views); compiled, element by element (no view is made)."""
    np.copyto(dst[at:at + count], src[start:start + count], where=cond)


def row_entry(rows, i):
    """Entry ``i`` of ``basis_rows``' result; compiled, Σ_m φ_m c[m, i] left to right."""
    return rows[i]


if HAVE_NUMBA:  # pragma: no cover - compiled
    @_overload(select)
    def _select_compiled(cond, a, b):
        if isinstance(cond, _nb_types.Boolean):
            return lambda cond, a, b: a if cond else b
        return lambda cond, a, b: np.where(cond, a, b)

    @_overload(clip_unit)
    def _clip_unit_compiled(x):
        if isinstance(x, _nb_types.Float):
            return lambda x: min(max(x, -1.0), 1.0)
        return lambda x: np.clip(x, -1.0, 1.0)

    @_overload(sign)
    def _sign_compiled(x):
        def impl(x):
            if x > 0.0:
                return 1.0
            if x < 0.0:
                return -1.0
            return 0.0 if x == 0.0 else x
        return impl

    @_overload(copy_where)
    def _copy_where_compiled(cond, dst, at, src, start, count):
        def impl(cond, dst, at, src, start, count):
            if cond:
                for i in range(count):
                    dst[at + i] = src[start + i]
        return impl

    @_overload(basis_rows)
    def _basis_rows_compiled(phi, c):
        return lambda phi, c: (phi, c)

    @_overload(row_entry)
    def _row_entry_compiled(rows, i):
        def impl(rows, i):
            phi, c = rows
            acc = 0.0
            for m in range(13):
                acc += phi[m] * c[m, i]
            return acc
        return impl


# ---------------------------------------------------------------------- the laws
@law
def clip_action(a, limit):
    """The action clip, element-wise: (|a| > 1, τ = clip(a, −1, 1) · τ_max)."""
    return np.abs(a) > 1.0, clip_unit(a) * limit


@law
def friction(qd, coulomb, viscous):
    """Coulomb + viscous joint friction f_r(q̇) [N·m], element-wise (section 4.1)."""
    return coulomb * sign(qd) + viscous * qd


@law
def disturbance_terms(t):
    """The five time functions of τ_d(t) at t [s]: sin t, sin 2t, sin(t − π),
    cos(2t − π/2), sin(3t/2) (scalars or arrays of t's shape)."""
    return (np.sin(t), np.sin(2.0 * t), np.sin(t - np.pi), np.cos(2.0 * t - np.pi / 2.0),
            np.sin(1.5 * t))


@law
def disturbance_torque(f, a, s):
    """τ_d = s · (a_i1 f_i1 + a_i2 f_i2) per joint, from ``disturbance_terms`` ``f`` and
    the six signed amplitudes ``a`` [N·m] (a11, a12, a21, a22, a31, a32): the paper's
    τ_d1 = a11 sin t + a12 sin 2t, τ_d2 = a21 sin(t − π) + a22 cos(2t − π/2),
    τ_d3 = a31 sin(3t/2) + a32 cos(2t − π/2). Returns the three joints' torques.
    (a + (−b)·c is a − b·c bit for bit, so the printed minus signs need no case.)"""
    return (s * (a[0] * f[0] + a[1] * f[1]), s * (a[2] * f[2] + a[3] * f[3]),
            s * (a[4] * f[4] + a[5] * f[3]))


@law
def trig_basis_terms(q2, q3):
    """φ and ∂φ/∂q2, ∂φ/∂q3 (13 values each) at q2, q3: φ = [1, cos θ_k, sin θ_k] for
    θ = (q2, q2+q3, 2q2, 2(q2+q3), 2q2+q3, q3)."""
    a = q2 + q3
    c0, c1, c2, c3, c4, c5 = (np.cos(q2), np.cos(a), np.cos(2.0 * q2), np.cos(2.0 * a),
                              np.cos(2.0 * q2 + q3), np.cos(q3))
    s0, s1, s2, s3, s4, s5 = (np.sin(q2), np.sin(a), np.sin(2.0 * q2), np.sin(2.0 * a),
                              np.sin(2.0 * q2 + q3), np.sin(q3))
    phi = (1.0, c0, c1, c2, c3, c4, c5, s0, s1, s2, s3, s4, s5)
    # ∂θ/∂q2 = (1, 1, 2, 2, 2, 0), ∂θ/∂q3 = (0, 1, 0, 2, 1, 1).
    d2 = (0.0, -s0 * 1.0, -s1 * 1.0, -s2 * 2.0, -s3 * 2.0, -s4 * 2.0, -s5 * 0.0,
          c0 * 1.0, c1 * 1.0, c2 * 2.0, c3 * 2.0, c4 * 2.0, c5 * 0.0)
    d3 = (0.0, -s0 * 0.0, -s1 * 1.0, -s2 * 0.0, -s3 * 2.0, -s4 * 1.0, -s5 * 1.0,
          c0 * 0.0, c1 * 1.0, c2 * 0.0, c3 * 2.0, c4 * 1.0, c5 * 1.0)
    return phi, d2, d3


@law
def mass_entries(rows, scale):
    """W's nine entries (row-major) = scale · Σ_m φ_m c_W[m, i] from ``basis_rows``."""
    return (scale * row_entry(rows, 0), scale * row_entry(rows, 1), scale * row_entry(rows, 2),
            scale * row_entry(rows, 3), scale * row_entry(rows, 4), scale * row_entry(rows, 5),
            scale * row_entry(rows, 6), scale * row_entry(rows, 7), scale * row_entry(rows, 8))


@law
def mass(q, cw, scale):
    """W's nine entries at q (indexed by joint) for basis coefficients ``cw`` (13, 9, …)."""
    return mass_entries(basis_rows(trig_basis_terms(q[1], q[2])[0], cw), scale)


@law
def _times_qd(rows, i, qd):
    """Row i of (Σ_m dφ_m c_W[m]) q̇, summed left to right."""
    return ((0.0 + row_entry(rows, 3 * i) * qd[0]) + row_entry(rows, 3 * i + 1) * qd[1]) \
        + row_entry(rows, 3 * i + 2) * qd[2]


@law
def dynamics(q, qd, cw, cg, scale):
    """W (nine entries, row-major) and h = Q q̇ + g (three) of the model with basis
    coefficients ``cw`` (13, 9, …), ``cg`` (13, 3, …) times ``scale``, at q, q̇ (indexed
    by joint). (Q q̇)_a = Σ_c (∂W/∂q_c q̇)_a q̇_c − ½ q̇ᵀ (∂W/∂q_a) q̇, with ∂W/∂q1 = 0."""
    phi, d2, d3 = trig_basis_terms(q[1], q[2])
    w2, w3, g = basis_rows(d2, cw), basis_rows(d3, cw), basis_rows(phi, cg)
    v20, v21, v22 = _times_qd(w2, 0, qd), _times_qd(w2, 1, qd), _times_qd(w2, 2, qd)
    v30, v31, v32 = _times_qd(w3, 0, qd), _times_qd(w3, 1, qd), _times_qd(w3, 2, qd)
    quad2 = qd[0] * v20 + qd[1] * v21 + qd[2] * v22
    quad3 = qd[0] * v30 + qd[1] * v31 + qd[2] * v32
    h = (scale * (v20 * qd[1] + v30 * qd[2] + row_entry(g, 0)),
         scale * (v21 * qd[1] + v31 * qd[2] - 0.5 * quad2 + row_entry(g, 1)),
         scale * (v22 * qd[1] + v32 * qd[2] - 0.5 * quad3 + row_entry(g, 2)))
    return mass_entries(basis_rows(phi, cw), scale), h


@law
def solve3(w, r0, r1, r2):
    """x = W⁻¹ r for W's nine entries (row-major) by cofactors (W is SPD, cond ≲ 15 here)."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7], w[8]
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    inv = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    return ((c00 * r0 + (a02 * a21 - a01 * a22) * r1 + (a01 * a12 - a02 * a11) * r2) * inv,
            (c01 * r0 + (a00 * a22 - a02 * a20) * r1 + (a02 * a10 - a00 * a12) * r2) * inv,
            (c02 * r0 + (a01 * a20 - a00 * a21) * r1 + (a00 * a11 - a01 * a10) * r2) * inv)


# ---------------------------------------------------------------------- the env's step
# The per-arm parameters and the per-step outputs of the env's step are columns of two
# float arrays, (n_arms, PARAM.size) and (n_arms, INFO.size), so a compiled call takes a
# handful of arrays whatever the number of fields. The column offsets are defined here
# once; the laws, the kernels and the code that fills and reads the arrays use these names.
class _Columns:
    """Named column offsets built from (name, width) pairs; ``size`` is the total width."""

    def __init__(self, fields: tuple[tuple[str, int], ...]) -> None:
        start = 0
        self.fields = fields
        for name, width in fields:
            setattr(self, name, start)
            start += width
        self.size = start

    def slice(self, name: str) -> slice:
        width = dict(self.fields)[name]
        start = getattr(self, name)
        return slice(start, start + width)


_PARAM_FIELDS = (
    ("torque_limit", 3),       # τ_max [N·m]
    ("disturbance_scale", 1),  # multiplies τ_d; 0 column when the disturbance is off
    ("disturbance_on", 1),     # 1.0 / 0.0
    ("friction_on", 1),        # 1.0 / 0.0
    ("same_model", 1),         # 1.0: nominal = s · true model (one solve gives D)
    ("scale_ratio", 1),        # s = nominal scale / true scale (used when same_model)
    ("true_scale", 1),         # scale of the true model
    ("nominal_scale", 1),      # scale of the nominal model
    ("w_pos", 1), ("w_vel", 1), ("w_rate", 1),
    ("max_velocity", 1),       # rad/s
    ("max_position", 1),       # rad
    ("episode_length_s", 1),   # s; inf when not set
    # τ_d,i = a_i1 f_i1(t) + a_i2 f_i2(t), amplitudes [N·m] signed by the plant reading
    # (fara_gym.plants.PlantReading.disturbance; printed: 4.5, 1.5, 6.5, −1.7, 5.5, 3.2).
    ("disturbance_amplitude", 6),
)
_INFO_FIELDS = (
    ("applied_torque", 3), ("disturbance_torque", 3), ("friction_torque", 3),
    ("lumped_disturbance", 3), ("tracking_error", 3), ("velocity_error", 3),
    ("reward_tracking", 1), ("reward_velocity", 1), ("reward_torque_rate", 1),
    ("reward", 1), ("time", 1),
    ("max_abs_velocity", 1), ("max_abs_position", 1),  # for the termination message
)
PARAM = _Columns(_PARAM_FIELDS)
INFO = _Columns(_INFO_FIELDS)
# Per-arm basis coefficients, (n_arms, 13, COEF.size): the true and the nominal model's
# c_W and c_g (``RobotModel.basis_coefficients``) side by side, one array for the kernel.
COEF = _Columns((("cw", 9), ("cg", 3), ("cw_n", 9), ("cg_n", 3)))
# Divergence codes (``code`` output of the post-step): 0 none, then the three reasons.
OK, NON_FINITE, TOO_FAST, TOO_FAR = 0, 1, 2, 3

# numba reads module globals as compile-time constants: plain ints, from the layouts.
_P_TL, _P_DS, _P_DON, _P_FON = PARAM.torque_limit, PARAM.disturbance_scale, PARAM.disturbance_on, PARAM.friction_on
_P_SAME, _P_RATIO, _P_ST, _P_SN = PARAM.same_model, PARAM.scale_ratio, PARAM.true_scale, PARAM.nominal_scale
_P_WP, _P_WV, _P_WR = PARAM.w_pos, PARAM.w_vel, PARAM.w_rate
_P_VMAX, _P_PMAX, _P_ELS = PARAM.max_velocity, PARAM.max_position, PARAM.episode_length_s
_P_DA = PARAM.disturbance_amplitude
_I_TAU, _I_TD, _I_FR, _I_D = INFO.applied_torque, INFO.disturbance_torque, INFO.friction_torque, INFO.lumped_disturbance
_I_E, _I_ED = INFO.tracking_error, INFO.velocity_error
_I_RT, _I_RV, _I_RR, _I_R, _I_T = (INFO.reward_tracking, INFO.reward_velocity,
                                   INFO.reward_torque_rate, INFO.reward, INFO.time)
_I_VM, _I_PM = INFO.max_abs_velocity, INFO.max_abs_position
_C_W, _C_G, _C_WN, _C_GN = COEF.cw, COEF.cg, COEF.cw_n, COEF.cg_n
_O_Q, _O_QD, _O_REF = OBS.q.start, OBS.qd.start, OBS.q_ref.start  # p_d, ṗ_d, p̈_d follow q_ref
_O_QREF, _O_QDREF, _O_TAU, _O_T = OBS.q_ref.start, OBS.qd_ref.start, OBS.torque.start, OBS.time.start
assert OBS.qd.start == _O_Q + 3 and OBS.qd_ref.start == _O_REF + 3 and OBS.qdd_ref.start == _O_REF + 6


@law
def joint_torques(a, limit, td, disturbance_on, friction_on, qd, coulomb, viscous):
    """One joint's torques before PyBullet's step, element-wise: (clipped, τ, τ_d, f_r,
    τ − f_r − τ_d) from the action a, τ_max, the disturbance τ_d (applied if
    ``disturbance_on``), friction (if ``friction_on``) at q̇ [N·m]."""
    clipped, tau = clip_action(a, limit)
    td = select(disturbance_on, td, 0.0)
    fr = select(friction_on, friction(qd, coulomb, viscous), 0.0)
    return clipped, tau, td, fr, tau - fr - td


@law
def lumped_one_solve(q, tau, resist, cw, ratio, scale):
    """D when Ŵ = s W, ĥ = s h (s = ``ratio``): D = W⁻¹(τ − h − f_r − τ_d) − W⁻¹(τ/s − h)
    = W⁻¹(τ (1 − 1/s) − f_r − τ_d), one solve and no h. ``resist``: f_r + τ_d."""
    c = 1.0 - 1.0 / ratio
    return solve3(mass(q, cw, scale), tau[0] * c - resist[0], tau[1] * c - resist[1], tau[2] * c - resist[2])


@law
def lumped_two_solves(q, qd, tau, resist, coef, scale, nominal_scale):
    """D = W⁻¹(τ − h − f_r − τ_d) − Ŵ⁻¹(τ − ĥ) from the true and the nominal model
    (``coef``: the arm's (13, COEF.size, …) coefficients)."""
    w, h = dynamics(q, qd, coef[:, _C_W:_C_W + 9], coef[:, _C_G:_C_G + 3], scale)
    x = solve3(w, tau[0] - h[0] - resist[0], tau[1] - h[1] - resist[1], tau[2] - h[2] - resist[2])
    w, h = dynamics(q, qd, coef[:, _C_WN:_C_WN + 9], coef[:, _C_GN:_C_GN + 3], nominal_scale)
    y = solve3(w, tau[0] - h[0], tau[1] - h[1], tau[2] - h[2])
    return x[0] - y[0], x[1] - y[1], x[2] - y[2]


def lumped_disturbance(q, qd, tau, resist, p, coef):
    """The exact lumped disturbance D (three joints) of ``lumped_one_solve`` where the arm's
    nominal model is a scaled true model, else ``lumped_two_solves``. numpy evaluates both
    and selects; compiled, the one the arm takes."""
    return select(p[_P_SAME] != 0.0,
                  lumped_one_solve(q, tau, resist, coef[:, _C_W:_C_W + 9], p[_P_RATIO], p[_P_ST]),
                  lumped_two_solves(q, qd, tau, resist, coef, p[_P_ST], p[_P_SN]))


if HAVE_NUMBA:  # pragma: no cover - compiled
    @_overload(lumped_disturbance)
    def _lumped_disturbance_compiled(q, qd, tau, resist, p, coef):
        def impl(q, qd, tau, resist, p, coef):
            if p[_P_SAME] != 0.0:
                return lumped_one_solve(q, tau, resist, coef[:, _C_W:_C_W + 9], p[_P_RATIO], p[_P_ST])
            return lumped_two_solves(q, qd, tau, resist, coef, p[_P_ST], p[_P_SN])
        return impl


@law
def divergence(x, max_velocity, max_position):
    """(finite, max |q̇|, max |q|, code) of a new state x (q, q̇ indexed 0…5): code OK, or
    NON_FINITE, TOO_FAST (|q̇| > max_velocity), TOO_FAR (|q| > max_position); the maxima
    are NaN for a non-finite state."""
    finite = (np.isfinite(x[0]) & np.isfinite(x[1]) & np.isfinite(x[2])
              & np.isfinite(x[3]) & np.isfinite(x[4]) & np.isfinite(x[5]))
    vmax = select(finite, np.maximum(np.maximum(np.abs(x[3]), np.abs(x[4])), np.abs(x[5])), np.nan)
    pmax = select(finite, np.maximum(np.maximum(np.abs(x[0]), np.abs(x[1])), np.abs(x[2])), np.nan)
    ok = (vmax <= max_velocity) & (pmax <= max_position)
    code = select(finite, select(ok, OK, select(vmax > max_velocity, TOO_FAST, TOO_FAR)), NON_FINITE)
    return finite, vmax, pmax, code


@law
def squares3(x0, x1, x2):
    """x0² + x1² + x2², summed left to right."""
    return (x0 * x0 + x1 * x1) + x2 * x2


@law
def reward_terms(e, ed, rate, p):
    """(−w_pos Σe², −w_vel Σė², −w_rate Σ(Δτ/τ_max)²) from the three joints' e, ė, rate."""
    return (-p[_P_WP] * squares3(e[0], e[1], e[2]), -p[_P_WV] * squares3(ed[0], ed[1], ed[2]),
            -p[_P_WR] * squares3(rate[0], rate[1], rate[2]))


@law
def observe(finite, new, ref_row, time, state, obs, info):
    """Write a step's observation (left as it was on a non-finite state) into ``obs``, the
    state into ``state``, and return the errors (e, ė) of the observation."""
    copy_where(finite, state, 0, new, 0, 6)
    copy_where(finite, obs, _O_Q, new, 0, 6)
    copy_where(finite, obs, _O_REF, ref_row, 0, 9)
    copy_where(finite, obs, _O_TAU, info, _I_TAU, 3)
    obs[_O_T] = select(finite, time, obs[_O_T])
    return ((obs[_O_Q] - obs[_O_QREF], obs[_O_Q + 1] - obs[_O_QREF + 1], obs[_O_Q + 2] - obs[_O_QREF + 2]),
            (obs[_O_QD] - obs[_O_QDREF], obs[_O_QD + 1] - obs[_O_QDREF + 1],
             obs[_O_QD + 2] - obs[_O_QDREF + 2]))


@law
def arm_outcome(code, truncated, k, max_steps):
    """(terminated, truncated) of an arm: a divergence code, truncation by episode
    length, or the step limit ``max_steps`` (−1: none)."""
    return code != 0, truncated | ((max_steps >= 0) & (k >= max_steps))


@law
def post_step_arm(new, ref_row, k, p, dt, state, prev_tau, obs, info):
    """Everything after PyBullet's step for one arm (compiled) or a batch (numpy, views
    indexed field first): the divergence check, the new state and observation (kept on a
    non-finite state), errors, rewards, time, into ``state``, ``prev_tau`` (becomes this
    step's τ), ``obs`` and ``info``. k: the step count after this step. Returns (code,
    truncated by ``episode_length_s``)."""
    finite, info[_I_VM], info[_I_PM], code = divergence(new, p[_P_VMAX], p[_P_PMAX])
    time = k * dt
    e, ed = observe(finite, new, ref_row, time, state, obs, info)
    rate = ((info[_I_TAU] - prev_tau[0]) / p[_P_TL], (info[_I_TAU + 1] - prev_tau[1]) / p[_P_TL + 1],
            (info[_I_TAU + 2] - prev_tau[2]) / p[_P_TL + 2])
    copy_where(True, prev_tau, 0, info, _I_TAU, 3)
    info[_I_E], info[_I_E + 1], info[_I_E + 2] = e
    info[_I_ED], info[_I_ED + 1], info[_I_ED + 2] = ed
    rt, rv, rr = reward_terms(e, ed, rate, p)
    info[_I_RT], info[_I_RV], info[_I_RR] = rt, rv, rr
    info[_I_R] = rt + rv + rr
    info[_I_T] = time
    return code, time >= p[_P_ELS] - 0.5 * dt


# ---------------------------------------------------------------------- compiled kernels
# Each loops over arms (and joints) calling the laws above; ``fara_gym.batch`` holds the
# numpy path, the same laws called once on whole batches.
@njit
def first_non_finite(action):  # pragma: no cover - compiled
    """Index of the first row of ``action`` (n, 3) holding NaN or inf, or -1."""
    for b in range(action.shape[0]):
        for j in range(3):
            if not math.isfinite(action[b, j]):
                return b
    return -1


@njit
def pre_step_kernel(action, k, p, coef, state, dt, coulomb, viscous,
                    tau_apply, info, clipped):  # pragma: no cover - compiled
    """Everything before PyBullet's step, for every arm. Returns the index of the first
    arm with a non-finite action (then nothing is written), or -1.

    action (n, 3) normalised; k (n,) steps since reset; p (n, PARAM.size); coef
    (n, 13, COEF.size) the true and nominal models' basis coefficients; state (n, 6) q, q̇.
    Writes tau_apply (n, 3) = τ − f_r − τ_d [N·m], the torque, disturbance, friction and
    D columns of info, and clipped (n, 3).
    """
    bad = first_non_finite(action)
    if bad >= 0:
        return bad
    # τ_d's trig terms depend on the step only: computed once for a run of arms at the
    # same step (every arm of a batch reset together), the same values.
    k_at = -1
    f = disturbance_terms(0.0)
    for b in range(action.shape[0]):
        if p[b, _P_DON] != 0.0 and k[b] != k_at:
            f = disturbance_terms(k[b] * dt)
            k_at = k[b]
        td = disturbance_torque(f, p[b, _P_DA:_P_DA + 6], p[b, _P_DS])
        for j in range(3):
            (clipped[b, j], info[b, _I_TAU + j], info[b, _I_TD + j], info[b, _I_FR + j],
             tau_apply[b, j]) = joint_torques(action[b, j], p[b, _P_TL + j], td[j],
                                              p[b, _P_DON] != 0.0, p[b, _P_FON] != 0.0,
                                              state[b, 3 + j], coulomb, viscous)
        row = info[b]
        resist = (row[_I_FR] + row[_I_TD], row[_I_FR + 1] + row[_I_TD + 1],
                  row[_I_FR + 2] + row[_I_TD + 2])
        row[_I_D], row[_I_D + 1], row[_I_D + 2] = lumped_disturbance(
            state[b, 0:3], state[b, 3:6], row[_I_TAU:_I_TAU + 3], resist, p[b], coef[b])
    return -1


@njit
def post_step_kernel(new, state, k, ref, ref_start, p, prev_tau, obs, info, code,
                     truncated, dt):  # pragma: no cover - compiled
    """Everything after PyBullet's step, for every arm (``post_step_arm``).

    new (n, 6) PyBullet's q, q̇; state (n, 6) and k (n,) are advanced (the state only
    when the new one is finite); ref (n, chunk, 9) the tabulated p_d, ṗ_d, p̈_d from step
    ref_start (n,); prev_tau (n, 3) becomes this step's τ. Writes obs (n, 19), the error,
    reward and time columns of info, code (n,) and truncated (n,).
    """
    for b in range(new.shape[0]):
        k[b] += 1
        code[b], truncated[b] = post_step_arm(new[b], ref[b, k[b] - ref_start[b]], k[b], p[b],
                                              dt, state[b], prev_tau[b], obs[b], info[b])


@njit
def outcome_kernel(code, core_truncated, k, max_steps, info, core_obs, terminated, truncated,
                   reward, obs):  # pragma: no cover - compiled
    """The vector env's per-step outcome of the core's latest step, in one call
    (``arm_outcome`` per arm, the reward column and a copy of the observation).

    code (n,), core_truncated (n,), k (n,), info (n, INFO.size), core_obs (n, 19): the
    core's buffers; max_steps: the vector env's step limit (-1: none). Writes terminated,
    truncated, reward (n,) and obs (n, 19) (not yet clipped); returns whether any arm
    terminated."""
    any_terminated = False
    for b in range(code.shape[0]):
        terminated[b], truncated[b] = arm_outcome(code[b], core_truncated[b], k[b], max_steps)
        any_terminated |= terminated[b]
        reward[b] = info[b, _I_R]
        obs[b, :] = core_obs[b, :]
    return any_terminated


# ---------------------------------------------------------------------- model kernels
@njit
def dynamics_one(q, qd, cw, cg, scale, w_out, h_out):  # pragma: no cover - compiled
    """``dynamics`` for one state (q, qd (3,)) into w_out (3, 3), h_out (3,)."""
    w, h = dynamics(q, qd, cw, cg, scale)
    for i in range(9):
        w_out[i // 3, i % 3] = w[i]
    h_out[0], h_out[1], h_out[2] = h


@njit
def solve3_one(w, r0, r1, r2, out):  # pragma: no cover - compiled
    """``solve3`` for one (3, 3) W into out (3,)."""
    out[0], out[1], out[2] = solve3((w[0, 0], w[0, 1], w[0, 2], w[1, 0], w[1, 1], w[1, 2],
                                     w[2, 0], w[2, 1], w[2, 2]), r0, r1, r2)


@njit
def dynamics_kernel(q, qd, cw, cg, scale, w_out, h_out):  # pragma: no cover - compiled
    """W (n, 3, 3) and h = Q q̇ + g (n, 3) into the output arrays, for q, qd (n, 3)."""
    for b in range(q.shape[0]):
        dynamics_one(q[b], qd[b], cw, cg, scale, w_out[b], h_out[b])


@njit
def mass_kernel(q, cw, scale, w_out):  # pragma: no cover - compiled
    """W (n, 3, 3) into ``w_out`` for q (n, 3)."""
    for b in range(q.shape[0]):
        w = mass(q[b], cw, scale)
        for i in range(9):
            w_out[b, i // 3, i % 3] = w[i]


@njit
def solve3_kernel(w, rhs, out):  # pragma: no cover - compiled
    """x = W⁻¹ rhs for (n, 3, 3) W and (n, 3) rhs, by cofactors."""
    for b in range(w.shape[0]):
        solve3_one(w[b], rhs[b, 0], rhs[b, 1], rhs[b, 2], out[b])
