"""The compiled AFxTSMC step (numba): Observer 3, the control law and eq. 19 in one call.

It mirrors, operation for operation, ``ControllerPolicy.compute_torque`` →
``TOSMO.step`` → ``AFxTSMC._control`` → ``AFxTSMC._adapt`` (the numpy reference); the
tests run both on the same closed loop and compare. Only used when
``fara_gym.kernels.backend() == "numba"``.
"""

from __future__ import annotations

import math

import numpy as np

from fara_gym.kernels import dynamics_one, njit, solve3_one

# Layout of the packed parameter vector (``AFxTSMC._kernel_params``).
PARAMS = ("psi1", "kappa1", "mu1", "rho1", "kappa2", "rho2", "c_gamma", "kappa3_signed", "rho3",
          "lam", "beta", "rho_res", "theta_bar", "theta0", "upsilon_floor", "decay_product",
          "pi1", "pi2", "pi3", "rho_obs", "dt")


@njit
def _sign(x):  # pragma: no cover - compiled
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@njit
def _spow(x, a):  # pragma: no cover - compiled
    return abs(x) ** a * _sign(x)


@njit
def afxtsmc_step(obs, reset, cw, cg, scale, p, v1, v2, dhat, qprev, qdprev, wprev, hprev, theta,
                 tau, s_out, ups_out, gain_out, dhat_out, ueq_out, ur_out):  # pragma: no cover
    psi1, kappa1, mu1, rho1, kappa2, rho2 = p[0], p[1], p[2], p[3], p[4], p[5]
    c_gamma, kappa3, rho3, lam, beta, rho_res = p[6], p[7], p[8], p[9], p[10], p[11]
    theta_bar, theta0, floor, decay_product = p[12], p[13], p[14], p[15] > 0.5
    pi1, pi2, pi3, rho_obs, dt = p[16], p[17], p[18], p[19], p[20]
    k = (1.0 / kappa1) ** (1.0 / rho1)
    phi = np.empty(13)
    d2 = np.empty(13)
    d3 = np.empty(13)
    w = np.empty((3, 3))
    h = np.empty(3)
    nominal = np.empty(3)
    a_eq = np.empty(3)
    a_r = np.empty(3)
    s_gain = np.empty(3)
    for b in range(obs.shape[0]):
        q = obs[b, 0:3]
        qd = obs[b, 3:6]
        dynamics_one(q, qd, cw, cg, scale, phi, d2, d3, w, h)
        if reset[b]:
            for i in range(3):
                theta[b, i] = theta0
        # Observer 3 (TOSMO.step): advance from the previous step, then re-initialise.
        solve3_one(wprev[b], obs[b, 15] - hprev[b, 0], obs[b, 16] - hprev[b, 1],
                   obs[b, 17] - hprev[b, 2], nominal)
        for i in range(3):
            err = qprev[b, i] - v1[b, i]
            v1_dot = pi1 * _spow(err, 2.0 / 3.0) + rho_obs * err + v2[b, i]
            v2_dot = nominal[i] + pi2 * _spow(err, 1.0 / 3.0) + rho_obs * (v1_dot - v2[b, i]) + dhat[b, i]
            d_dot = pi3 * _sign(err)
            v1[b, i] = v1[b, i] + dt * v1_dot
            v2[b, i] = v2[b, i] + dt * v2_dot
            dhat[b, i] = dhat[b, i] + dt * d_dot
            if reset[b]:
                v1[b, i] = q[i]
                v2[b, i] = qd[i]
                dhat[b, i] = 0.0
            qprev[b, i] = q[i]
            qdprev[b, i] = qd[i]
            hprev[b, i] = h[i]
            for j in range(3):
                wprev[b, i, j] = w[i, j]
        # The control law (AFxTSMC._control).
        for i in range(3):
            e1 = q[i] - obs[b, 6 + i]
            e2 = qd[i] - obs[b, 9 + i]
            ups = psi1 * _spow(e1, mu1) + e2
            s = e1 + k * _spow(ups, 1.0 / rho1)
            upf = max(abs(ups), floor)
            s_gain[i] = k / rho1 * upf ** (1.0 / rho1 - 1.0)
            s_inv = rho1 / k * upf ** (1.0 - 1.0 / rho1)
            a_eq[i] = obs[b, 12 + i] - psi1 * mu1 * abs(e1) ** (mu1 - 1.0) * e2 - dhat[b, i] - s_inv * e2
            gamma = 1.0 + c_gamma * abs(s) ** (2.0 * (1.0 - rho2))
            a_r[i] = -(kappa2 * gamma * _spow(s, rho2) + theta[b, i] * _sign(s))
            s_out[b, i] = s
            ups_out[b, i] = ups
            gain_out[b, i] = theta[b, i]
            dhat_out[b, i] = dhat[b, i]
        for i in range(3):
            ue = h[i]
            ur = 0.0
            for j in range(3):
                ue += w[i, j] * a_eq[j]
                ur += w[i, j] * a_r[j]
            ueq_out[b, i] = ue
            ur_out[b, i] = ur
            tau[b, i] = ue + ur
        # Eq. 19 (AFxTSMC._adapt), after the torque used the current θ̂.
        for i in range(3):
            abs_s = abs(s_out[b, i])
            if abs_s >= rho_res:
                growth = s_gain[i] * (abs_s + kappa3 * _spow(theta[b, i] - theta_bar, rho3)) / lam
                theta[b, i] = theta[b, i] + dt * growth
            else:
                if decay_product:
                    rate = (rho_res * abs_s + beta * math.exp(-abs_s)) / lam
                else:
                    rate = ((rho_res - abs_s) + beta * math.exp(-abs_s)) / lam
                theta[b, i] = theta[b, i] * math.exp(-rate * dt)
