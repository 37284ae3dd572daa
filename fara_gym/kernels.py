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
    """φ and ∂φ/∂q2, ∂φ/∂q3 (13,) of ``fara_gym.model._trig_basis`` for one state."""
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
