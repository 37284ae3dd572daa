"""Optional compiled kernels (numba) for the per-step hot path, with the numpy code as reference.

At one environment, numpy spends most of a step in call overhead (~1 µs per ufunc call,
dozens of calls per model evaluation), not in arithmetic. These kernels do the same
arithmetic as ``RobotModel`` in one compiled call per batch. They are used when numba is
installed (the ``fast`` extra) unless ``FARA_GYM_BACKEND=numpy``; the numpy path stays the
reference, and the tests check that both give the same numbers (to floating-point
reordering: a 3×3 solve by cofactors instead of LAPACK, sums in another order).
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


@njit
def trig_basis_into(q2, q3, phi, d2, d3):  # pragma: no cover - compiled
    """φ and ∂φ/∂q2, ∂φ/∂q3 (13,) of ``fara_gym.model.trig_basis`` for one state."""
    a = q2 + q3
    th = (q2, a, 2.0 * q2, 2.0 * a, 2.0 * q2 + q3, q3)
    t2 = (1.0, 1.0, 2.0, 2.0, 2.0, 0.0)
    t3 = (0.0, 1.0, 0.0, 2.0, 1.0, 1.0)
    phi[0] = 1.0
    d2[0] = 0.0
    d3[0] = 0.0
    for k in range(6):
        c = math.cos(th[k])
        s = math.sin(th[k])
        phi[1 + k] = c
        phi[7 + k] = s
        d2[1 + k] = -s * t2[k]
        d2[7 + k] = c * t2[k]
        d3[1 + k] = -s * t3[k]
        d3[7 + k] = c * t3[k]


@njit
def dynamics_kernel(q, qd, cw, cg, scale, w_out, h_out):  # pragma: no cover - compiled
    """W (n, 3, 3) and h = Q q̇ + g (n, 3) into the output arrays, for q, qd (n, 3)."""
    phi = np.empty(13)
    d2 = np.empty(13)
    d3 = np.empty(13)
    for b in range(q.shape[0]):
        dynamics_one(q[b], qd[b], cw, cg, scale, phi, d2, d3, w_out[b], h_out[b])


@njit
def mass_one(q, cw, scale, phi, d2, d3, w_out):  # pragma: no cover - compiled
    """W (3, 3) into ``w_out`` for one state q (3,)."""
    trig_basis_into(q[1], q[2], phi, d2, d3)
    for i in range(9):
        acc = 0.0
        for m in range(13):
            acc += phi[m] * cw[m, i]
        w_out[i // 3, i % 3] = scale * acc


@njit
def mass_kernel(q, cw, scale, w_out):  # pragma: no cover - compiled
    """W (n, 3, 3) into ``w_out`` for q (n, 3)."""
    phi = np.empty(13)
    d2 = np.empty(13)
    d3 = np.empty(13)
    for b in range(q.shape[0]):
        mass_one(q[b], cw, scale, phi, d2, d3, w_out[b])


@njit
def solve3_kernel(w, rhs, out):  # pragma: no cover - compiled
    """x = W⁻¹ rhs for (n, 3, 3) W and (n, 3) rhs, by cofactors (W is SPD, cond ≲ 15 here)."""
    for b in range(w.shape[0]):
        solve3_one(w[b], rhs[b, 0], rhs[b, 1], rhs[b, 2], out[b])


@njit
def dynamics_one(q, qd, cw, cg, scale, phi, d2, d3, w_out, h_out):  # pragma: no cover
    """``dynamics_kernel`` for one state (q, qd (3,)) into w_out (3, 3), h_out (3,)."""
    trig_basis_into(q[1], q[2], phi, d2, d3)
    v2 = np.zeros(3)
    v3 = np.zeros(3)
    for i in range(3):
        g = 0.0
        for m in range(13):
            g += phi[m] * cg[m, i]
        for j in range(3):
            acc = 0.0
            acc2 = 0.0
            acc3 = 0.0
            for m in range(13):
                acc += phi[m] * cw[m, 3 * i + j]
                acc2 += d2[m] * cw[m, 3 * i + j]
                acc3 += d3[m] * cw[m, 3 * i + j]
            w_out[i, j] = scale * acc
            v2[i] += acc2 * qd[j]
            v3[i] += acc3 * qd[j]
        h_out[i] = g
    quad2 = qd[0] * v2[0] + qd[1] * v2[1] + qd[2] * v2[2]
    quad3 = qd[0] * v3[0] + qd[1] * v3[1] + qd[2] * v3[2]
    h_out[0] = scale * (v2[0] * qd[1] + v3[0] * qd[2] + h_out[0])
    h_out[1] = scale * (v2[1] * qd[1] + v3[1] * qd[2] - 0.5 * quad2 + h_out[1])
    h_out[2] = scale * (v2[2] * qd[1] + v3[2] * qd[2] - 0.5 * quad3 + h_out[2])


@njit
def solve3_one(w, r0, r1, r2, out):  # pragma: no cover
    """x = W⁻¹ r for one (3, 3) W, by cofactors."""
    a00, a01, a02 = w[0, 0], w[0, 1], w[0, 2]
    a10, a11, a12 = w[1, 0], w[1, 1], w[1, 2]
    a20, a21, a22 = w[2, 0], w[2, 1], w[2, 2]
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    inv = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    out[0] = (c00 * r0 + (a02 * a21 - a01 * a22) * r1 + (a01 * a12 - a02 * a11) * r2) * inv
    out[1] = (c01 * r0 + (a00 * a22 - a02 * a20) * r1 + (a02 * a10 - a00 * a12) * r2) * inv
    out[2] = (c02 * r0 + (a01 * a20 - a00 * a21) * r1 + (a00 * a11 - a01 * a10) * r2) * inv


@njit
def mass_solve_kernel(q, rhs, cw, scale, out):  # pragma: no cover - compiled
    """x = W(q)⁻¹ rhs for q, rhs (n, 3): the env's lumped disturbance in one call."""
    phi = np.empty(13)
    d2 = np.empty(13)
    d3 = np.empty(13)
    w = np.empty((3, 3))
    for b in range(q.shape[0]):
        mass_one(q[b], cw, scale, phi, d2, d3, w)
        solve3_one(w, rhs[b, 0], rhs[b, 1], rhs[b, 2], out[b])


# ---------------------------------------------------------------------- the env's step
# The per-arm parameters and the per-step outputs of the env's step are columns of two
# float arrays, (n_arms, PARAM.size) and (n_arms, INFO.size), so a compiled call takes a
# handful of arrays whatever the number of fields. The column offsets are defined here
# once; the kernels, the numpy reference (``fara_gym.batch``) and the code that fills and
# reads the arrays all use these names.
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
assert OBS.qd_ref.start == _O_REF + 3 and OBS.qdd_ref.start == _O_REF + 6  # ref's 9 columns


@njit
def _sign(x):  # pragma: no cover - compiled
    # np.sign's convention: sign(±0) = +0, sign(NaN) = NaN (numba's np.sign keeps -0).
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0 if x == 0.0 else x


@njit
def pre_step_kernel(action, k, p, coef, state, dt, coulomb, viscous,
                    tau_apply, info, clipped):  # pragma: no cover - compiled
    """Everything before PyBullet's step, for every arm; ``fara_gym.batch.pre_step_numpy``
    is the reference. Returns the index of the first arm with a non-finite action (then
    nothing is written), or -1.

    action (n, 3) normalised; k (n,) steps since reset; p (n, PARAM.size); coef
    (n, 13, COEF.size) the true and nominal models' basis coefficients; state (n, 6) q, q̇. Writes tau_apply (n, 3) = τ − f_r − τ_d [N·m], the torque, disturbance,
    friction and D columns of info, and clipped (n, 3).
    """
    n = action.shape[0]
    for b in range(n):
        for j in range(3):
            if not math.isfinite(action[b, j]):
                return b
    phi = np.empty(13)
    d2 = np.empty(13)
    d3 = np.empty(13)
    w = np.empty((3, 3))
    h = np.empty(3)
    x = np.empty(3)
    tau = np.empty(3)
    rhs = np.empty(3)
    # The disturbance's five trig terms depend on the step only: computed once for a run
    # of arms at the same step (every arm of a batch reset together), the same values.
    k_at = -1
    f1 = f2 = f3 = f4 = f5 = 0.0
    for b in range(n):
        t = k[b] * dt
        for j in range(3):
            a = action[b, j]
            clipped[b, j] = abs(a) > 1.0
            tau[j] = min(max(a, -1.0), 1.0) * p[b, _P_TL + j]
        if p[b, _P_DON] != 0.0:
            if k[b] != k_at:
                f1 = math.sin(t)
                f2 = math.sin(2.0 * t)
                f3 = math.sin(t - math.pi)
                f4 = math.cos(2.0 * t - math.pi / 2.0)
                f5 = math.sin(1.5 * t)
                k_at = k[b]
            s = p[b, _P_DS]
            # a + (−b)·c is a − b·c bit for bit: the printed reading's numbers are unchanged.
            td0 = s * (p[b, _P_DA] * f1 + p[b, _P_DA + 1] * f2)
            td1 = s * (p[b, _P_DA + 2] * f3 + p[b, _P_DA + 3] * f4)
            td2 = s * (p[b, _P_DA + 4] * f5 + p[b, _P_DA + 5] * f4)
        else:
            td0 = td1 = td2 = 0.0
        info[b, _I_TD] = td0
        info[b, _I_TD + 1] = td1
        info[b, _I_TD + 2] = td2
        for j in range(3):
            qd = state[b, 3 + j]
            fr = coulomb * _sign(qd) + viscous * qd if p[b, _P_FON] != 0.0 else 0.0
            td = info[b, _I_TD + j]
            info[b, _I_FR + j] = fr
            info[b, _I_TAU + j] = tau[j]
            tau_apply[b, j] = tau[j] - fr - td
            rhs[j] = fr + td  # what resists: f_r + τ_d
        q = state[b, 0:3]
        if p[b, _P_SAME] != 0.0:
            # Ŵ = s W, ĥ = s h: D = W⁻¹(τ − h − f_r − τ_d) − W⁻¹(τ/s − h), one solve, no h.
            c = 1.0 - 1.0 / p[b, _P_RATIO]
            mass_one(q, coef[b, :, _C_W:_C_W + 9], p[b, _P_ST], phi, d2, d3, w)
            solve3_one(w, tau[0] * c - rhs[0], tau[1] * c - rhs[1], tau[2] * c - rhs[2], x)
            for j in range(3):
                info[b, _I_D + j] = x[j]
        else:
            qdv = state[b, 3:6]
            dynamics_one(q, qdv, coef[b, :, _C_W:_C_W + 9], coef[b, :, _C_G:_C_G + 3],
                         p[b, _P_ST], phi, d2, d3, w, h)
            solve3_one(w, tau[0] - h[0] - rhs[0], tau[1] - h[1] - rhs[1],
                       tau[2] - h[2] - rhs[2], x)
            for j in range(3):
                info[b, _I_D + j] = x[j]
            dynamics_one(q, qdv, coef[b, :, _C_WN:_C_WN + 9], coef[b, :, _C_GN:_C_GN + 3],
                         p[b, _P_SN], phi, d2, d3, w, h)
            solve3_one(w, tau[0] - h[0], tau[1] - h[1], tau[2] - h[2], x)
            for j in range(3):
                info[b, _I_D + j] = info[b, _I_D + j] - x[j]
    return -1


@njit
def post_step_kernel(new, state, k, ref, ref_start, p, prev_tau, obs, info, code,
                     truncated, dt):  # pragma: no cover - compiled
    """Everything after PyBullet's step, for every arm; ``fara_gym.batch.post_step_numpy``
    is the reference.

    new (n, 6) PyBullet's q, q̇; state (n, 6) and k (n,) are advanced (the state only
    when the new one is finite); ref (n, chunk, 9) the tabulated p_d, ṗ_d, p̈_d from step
    ref_start (n,); prev_tau (n, 3) becomes this step's τ. Writes obs (n, 19) (left as it
    was on a non-finite state), the error, reward and time columns of info, code (n,)
    and truncated (n,) (by ``episode_length_s``).
    """
    for b in range(new.shape[0]):
        k[b] += 1
        finite = True
        vmax = 0.0
        pmax = 0.0
        for j in range(3):
            qj = new[b, j]
            vj = new[b, 3 + j]
            if not (math.isfinite(qj) and math.isfinite(vj)):
                finite = False
            vmax = max(vmax, abs(vj))
            pmax = max(pmax, abs(qj))
        if not finite:
            vmax = pmax = math.nan
            code[b] = 1
        elif vmax <= p[b, _P_VMAX] and pmax <= p[b, _P_PMAX]:
            code[b] = 0
        elif vmax > p[b, _P_VMAX]:
            code[b] = 2
        else:
            code[b] = 3
        info[b, _I_VM] = vmax
        info[b, _I_PM] = pmax
        time = k[b] * dt
        if finite:
            row = k[b] - ref_start[b]
            for j in range(3):
                state[b, j] = obs[b, _O_Q + j] = new[b, j]
                state[b, 3 + j] = obs[b, _O_QD + j] = new[b, 3 + j]
                obs[b, _O_TAU + j] = info[b, _I_TAU + j]
            for j in range(9):
                obs[b, _O_REF + j] = ref[b, row, j]
            obs[b, _O_T] = time
        se = 0.0
        sed = 0.0
        sr = 0.0
        for j in range(3):
            e = obs[b, _O_Q + j] - obs[b, _O_QREF + j]
            ed = obs[b, _O_QD + j] - obs[b, _O_QDREF + j]
            tau = info[b, _I_TAU + j]
            r = (tau - prev_tau[b, j]) / p[b, _P_TL + j]
            prev_tau[b, j] = tau
            info[b, _I_E + j] = e
            info[b, _I_ED + j] = ed
            se += e * e
            sed += ed * ed
            sr += r * r
        rt = -p[b, _P_WP] * se
        rv = -p[b, _P_WV] * sed
        rr = -p[b, _P_WR] * sr
        info[b, _I_RT] = rt
        info[b, _I_RV] = rv
        info[b, _I_RR] = rr
        info[b, _I_R] = rt + rv + rr
        info[b, _I_T] = time
        truncated[b] = time >= p[b, _P_ELS] - 0.5 * dt


@njit
def outcome_kernel(code, core_truncated, k, max_steps, info, core_obs, terminated, truncated,
                   reward, obs):  # pragma: no cover - compiled
    """The vector env's per-step outcome of the core's latest step, in one call:
    ``FaraAT2VectorEnv._outcome`` and a copy of the core's observation (the numpy reference).

    code (n,), core_truncated (n,), k (n,), info (n, INFO.size), core_obs (n, 19): the
    core's buffers; max_steps: the vector env's step limit (-1: none). Writes terminated
    (code ≠ 0), truncated (by episode length or the step limit), reward (INFO.reward) (n,)
    and obs (n, 19) (a copy, not yet clipped); returns whether any arm terminated."""
    any_terminated = False
    for b in range(code.shape[0]):
        t = code[b] != 0
        terminated[b] = t
        any_terminated |= t
        truncated[b] = core_truncated[b] or (max_steps >= 0 and k[b] >= max_steps)
        reward[b] = info[b, _I_R]
        for j in range(core_obs.shape[1]):
            obs[b, j] = core_obs[b, j]
    return any_terminated
