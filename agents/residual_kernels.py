"""Compiled copies of ``ResidualVectorEnv``'s per-substep arithmetic (numba).

``agents.vector_residual.ResidualVectorEnv`` composes each agent step of ``action_repeat``
physics substeps; at 16 arms its numpy code spent more per substep in ufunc call overhead
(~1 µs a call, some thirty calls) than PyBullet spends per arm. These kernels do the same
arithmetic, element by element, in three calls per substep:

- ``gate_kernel``: the raw residual scale·a before the map (``restoring_only``, the
  error gate with or without its dead band) and the rows the wrapper returns as exact
  zeros (``active_after_s``, a closed gate on every joint);
- ``torque_kernel``: those rows zeroed, the residual's low-pass filter and its memory,
  τ = τ_base + r and the normalised action τ / τ_max;
- ``shaping_kernel``: the reward shaping (action penalty, log-error term, termination
  penalty), the agent step's sums and records, and the base controller's observation
  with the residual hidden.

They are exact copies, not approximations: only +, −, ×, ÷, |·|, comparisons and sums
left to right (numpy's order for three terms), no transcendental function (the log10 of
the shaping and the nominal model's mass matrix stay in numpy, whose SIMD loops compiled
code cannot match bit for bit) and no fast-math, so every number is the numpy path's bit
for bit (``tests/agents/test_residual_kernels.py`` compares them on every branch). The
numpy code of ``ResidualVectorEnv`` stays the reference and the path without numba
(``FARA_GYM_BACKEND=numpy``).
"""

from __future__ import annotations

from fara_gym.kernels import njit
from fara_gym.spaces import OBS

_Q, _QREF = OBS.q.start, OBS.q_ref.start
_TIME, _TORQUE = OBS.time.start, OBS.torque.start


@njit
def gate_kernel(obs, a, scale, use_time, t_zero, restoring, use_gate, gate_error, floor,
                use_floor, res, zero):
    """The gated raw residual and its zero rows (``ResidualVectorEnv._gate``'s numpy).

    Args:
        obs: (n, 19) env observations; a: (n, 3) clipped agent actions; scale: (3,) [N·m].
        use_time, t_zero: rows with time < t_zero [s] are zero (``active_after_s``).
        restoring: keep only the part that pushes each joint toward its reference.
        use_gate, gate_error [rad]: the error gate (off: no gate); floor (3,) [rad] and
            use_floor: its dead band (a row whose three gates are 0 is zero).
        res: (n, 3) out, scale·a gated (not yet mapped); zero: (n,) bool out.

    Returns:
        The number of zero rows.
    """
    n = obs.shape[0]
    count = 0
    for i in range(n):
        z = use_time and obs[i, _TIME] < t_zero
        open_any = False
        for j in range(3):
            r = scale[j] * a[i, j]
            err = obs[i, _Q + j] - obs[i, _QREF + j]
            if restoring and r * err > 0.0:
                r = 0.0
            if use_gate:
                e = abs(err)
                if use_floor:
                    g = (e - floor[j]) / gate_error
                    if g == g:  # np.clip(g, 0, 1): NaN stays NaN
                        g = g if g > 0.0 else 0.0
                        g = g if g < 1.0 else 1.0
                    if g != 0.0:  # np.any: NaN counts as open
                        open_any = True
                    r = r * g
                else:
                    g = e / gate_error
                    if g == g:  # np.minimum(1.0, g): NaN stays NaN
                        g = 1.0 if 1.0 < g else g
                    r = r * g
            res[i, j] = r
        if use_gate and use_floor and not open_any:
            z = True
        zero[i] = z
        if z:
            count += 1
    return count


@njit
def torque_kernel(res, zero, any_zero, filtered, gain, last, live, all_live, base_tau,
                  torque_limit, action):
    """The substep's normalised torque from the mapped residual (``ResidualVectorEnv``'s
    numpy after ``_residual``).

    Args:
        res: (n, 3) mapped residual [N·m] (rows of ``zero`` ignored when ``any_zero``).
        filtered, gain: the low-pass r = r_last + gain·(r − r_last) (off: r itself).
        last: (n, 3) the filter's memory [N·m], updated in place for the ``live`` (n,)
            rows (every row when ``all_live``).
        base_tau, torque_limit: (n, 3) [N·m].
        action: (n, 3) out, (τ_base + r) / τ_max.
    """
    n = res.shape[0]
    for i in range(n):
        zi = any_zero and zero[i]
        keep = all_live or live[i]
        for j in range(3):
            r = 0.0 if zi else res[i, j]
            if filtered:
                r = last[i, j] + gain * (r - last[i, j])
            if keep:
                last[i, j] = r
            action[i, j] = (base_tau[i, j] + r) / torque_limit[i, j]


@njit
def shaping_kernel(reward, logs, term, trunc, shaping, log_weight, penalty, end_penalty,
                   total, tracking_error, applied, errors_j, torques_j, obs, last, hide,
                   hidden, ended):
    """One substep's reward terms and records for every arm (all arms still live).

    Args:
        reward: (n,) the env's reward; logs: (n, 3) log10(1 + |e|/floor) (numpy's);
        term, trunc: (n,) bool; shaping: add the terms (else the env's reward alone).
        log_weight, end_penalty: the weights w' and the termination penalty, as
            ``RewardShaping``'s; penalty: (n,) −w Σa² of the agent step.
        total: (n,) the agent step's reward sum, added to in place.
        tracking_error, applied: (n, 3) the substep's; copied to errors_j, torques_j.
        obs: (n, 19) the new observations; last: (n, 3) the applied residual [N·m].
        hide, hidden: when ``hide``, hidden (n, 19) := obs with ``last`` taken off the
            applied torque (the base controller's own command).
        ended: (n,) bool out, term | trunc.

    Returns:
        Whether some arm ended.
    """
    n = reward.shape[0]
    neg_w = -log_weight
    any_ended = False
    for i in range(n):
        r = reward[i]
        if shaping:
            log_term = neg_w * (logs[i, 0] + logs[i, 1] + logs[i, 2])
            end = -end_penalty if term[i] else 0.0
            r = r + penalty[i] + log_term + end
        total[i] += r
        e = term[i] or trunc[i]
        ended[i] = e
        any_ended = any_ended or e
        for j in range(3):
            errors_j[i, j] = tracking_error[i, j]
            torques_j[i, j] = applied[i, j]
        if hide:
            for k in range(obs.shape[1]):
                hidden[i, k] = obs[i, k]
            for j in range(3):
                hidden[i, _TORQUE + j] = obs[i, _TORQUE + j] - last[i, j]
    return any_ended
