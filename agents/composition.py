"""The residual composition, written once: gate, filter, reward shaping, hidden residual and
the agent's features as pure functions on arrays of n arms.

Every function below takes arrays of any shape ``(..., 3)`` (one row per arm) or the
scalars of one element, and a ``ResidualParams`` record read by name, with no side
effect: the numpy path (``FARA_GYM_BACKEND=numpy``) calls them on whole ``(n, 3)``
arrays; with numba they are inlined into the three compiled loops at the bottom
(``gate_kernel``, ``torque_kernel``, ``shaping_kernel``), which call the same functions
one element at a time, the pattern of ``controllers.laws``. Both paths use only +, −, ×,
÷, |·|, comparisons and sums left to right, so they agree bit for bit (tested); the
transcendental pieces (the log-error term, the nominal mass matrix of ``map_residual``,
the features' sin and cos) are numpy on whole arrays in both paths.

``Composition`` composes one physics step of n arms from them; ``agents.wrappers`` (one
env, n = 1) and ``agents.vector_residual`` (n arms of one world) both run it. Torques stay
in N·m from the base controller's output to the env boundary, where ``torque_kernel``
divides once by the torque limit.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import numpy as np
from numpy.typing import NDArray

from controllers.laws import as_struct, jitable, select
from fara_gym.kernels import backend, njit
from fara_gym.spaces import OBS

FEATURE_DIMS = {"full": 20, "no_time": 18}  # feature set -> observation length
OBS_DIM_AGENT = FEATURE_DIMS["full"]
LOG_ERROR_FLOOR = 1e-7  # rad: the log feature is linear below, logarithmic above
_Q, _QREF = OBS.q.start, OBS.q_ref.start
_TIME, _TORQUE = OBS.time.start, OBS.torque.start


class ResidualParams(NamedTuple):
    """The composition's scalars, by name (``residual_params``); per-joint values (scale,
    gate floor) are arrays of their own."""

    use_gate: bool  # the error gate g = min(1, |e|/gate_error) (or its dead band)
    use_floor: bool  # the dead band: g = clip((|e| − floor)/gate_error, 0, 1)
    gate_error: float  # [rad] (1 when there is no gate)
    restoring: bool  # keep r_i only where r_i·e1_i ≤ 0
    t_zero: float  # [s] the residual is 0 at times below (active_after_s − dt/2)
    filtered: bool  # the first-order low-pass on the residual
    gain: float  # its exact discretisation 1 − exp(−dt/T)
    shaping: bool  # any reward term on
    log_weight: float  # w' of −w' Σ log10(1 + |e|/1e-7)
    end_penalty: float  # subtracted once at a termination


def residual_params(config: Any, dt: float) -> ResidualParams:
    """The record of a ``ResidualConfig`` at physics step ``dt`` [s]."""
    filter_s = config.residual_filter_s
    gain = float(1.0 - np.exp(-dt / filter_s)) if filter_s > 0 else 1.0
    return ResidualParams(
        use_gate=config.gate_error is not None, use_floor=bool(np.any(np.asarray(config.gate_floor) > 0)),
        gate_error=1.0 if config.gate_error is None else config.gate_error,
        restoring=config.restoring_only, t_zero=config.active_after_s - 0.5 * dt,
        filtered=bool(gain != 1.0), gain=gain,
        shaping=bool(config.action_penalty or config.log_error_weight or config.termination_penalty),
        log_weight=config.log_error_weight, end_penalty=config.termination_penalty)


# ---------------------------------------------------------------------- the laws
@jitable
def gate_value(err, floor, p):
    """g ∈ [0, 1] of the error e1 [rad]: clip((|e1| − floor)/gate_error, 0, 1) with the
    dead band, min(1, |e1|/gate_error) without (NaN stays NaN, an open gate)."""
    e = np.abs(err)
    if p.use_floor:
        g = (e - floor) / p.gate_error
        return select(g < 0.0, 0.0, select(g > 1.0, 1.0, g))
    g = e / p.gate_error
    return select(g > 1.0, 1.0, g)


@jitable
def residual_gate(r, err, floor, p):
    """The raw residual r = scale·a [N·m] kept where it restores (``restoring``) and
    gated; returns (r, g) with g = 1 without a gate."""
    kept = select(p.restoring & (r * err > 0.0), 0.0, r)
    if p.use_gate:
        g = gate_value(err, floor, p)
        return kept * g, g
    return kept, 1.0


@jitable
def zero_row(t, g0, g1, g2, p):
    """Whether an arm's residual is exactly 0 (whatever a map would round to): before
    ``t_zero`` [s], or a dead-band gate closed on all three joints."""
    closed = (g0 == 0.0) & (g1 == 0.0) & (g2 == 0.0)
    return (t < p.t_zero) | (closed & p.use_floor)


@jitable
def low_pass(r, last, p):
    """The filtered residual [N·m] from its last value (r itself without the filter)."""
    if p.filtered:
        return last + p.gain * (r - last)
    return r


@jitable
def unit_torque(base_tau, r, torque_limit):
    """The env's normalised action (τ_base + r)/τ_max: the one conversion of the step."""
    return (base_tau + r) / torque_limit


@jitable
def log_term(log0, log1, log2, p):
    """−w' Σ log10(1 + |e1|/1e-7) from the three joints' ``log_error``."""
    return (-p.log_weight) * (log0 + log1 + log2)


@jitable
def shaped_reward(reward, penalty, log0, log1, log2, terminated, p):
    """reward − w Σa² (``penalty``) + ``log_term`` − the termination penalty."""
    if not p.shaping:
        return reward
    end = select(terminated, -p.end_penalty, 0.0)
    return reward + penalty + log_term(log0, log1, log2, p) + end


@jitable
def hidden_torque(applied, last):
    """The base controller's own command: the applied torque less the residual [N·m]."""
    return applied - last


# ---------------------------------------------------------------------- numpy-only pieces
def log_error(e: NDArray) -> NDArray:
    """log10(1 + |e|/1e-7) (..., 3): the decade of each error, for the features and the reward."""
    return np.log10(1.0 + np.abs(e) / LOG_ERROR_FLOOR)


def action_penalty(a: NDArray, weight: float) -> NDArray:
    """−w Σa² (n,) of the clipped agent actions (n, 3)."""
    return -weight * (a[:, None, :] @ a[:, :, None])[:, 0, 0]


def agent_features(obs: NDArray, base_torque: NDArray, scale: NDArray, features: str = "full") -> NDArray:
    """The agent's observations (..., 20) float32 (``"no_time"``: (..., 18)) from the env's
    (..., 19) and the base torques (..., 3) [N·m]: e1 ×100, sign(e1)·log10(1 + |e1|/1e-7)/8,
    ė1 ×10, q, q̇, τ_base/scale and (``"full"``) sin, cos of the time at 1 rad/s."""
    e = obs[..., OBS.q] - obs[..., OBS.q_ref]
    ed = obs[..., OBS.qd] - obs[..., OBS.qd_ref]
    parts = [100.0 * e, np.sign(e) * log_error(e) / 8.0, 10.0 * ed, obs[..., OBS.q], obs[..., OBS.qd],
             base_torque / scale]
    if features == "full":
        t = obs[..., OBS.time]
        parts += [np.sin(t), np.cos(t)]
    return np.concatenate(parts, axis=-1).astype(np.float32)


def map_residual(space: str, model: Any, q: NDArray, res: NDArray) -> NDArray:
    """``res`` (n, 3) mapped by the nominal mass matrix Ŵ(q) of ``model``: ``"torque"``
    as is, ``"acceleration"`` Ŵ·r, ``"decoupled"`` Ŵ·diag(Ŵ⁻¹)·r."""
    if space == "torque":
        return res
    w_nom = model.mass_matrix(q)
    if space == "decoupled":
        res = res * np.diagonal(np.linalg.inv(w_nom), axis1=-2, axis2=-1)
    return (w_nom @ res[..., None])[..., 0]


# ---------------------------------------------------------------------- one physics step
class Composition:
    """One physics step of n arms: τ = τ_base + low_pass(M(q)·gate(scale·a)) → τ/τ_max,
    the reward terms and the base controller's input; the filter's memory ``last``.

    Args: config: a ``ResidualConfig``; dt [s]; torque_limit (n, 3) [N·m]; compiled: run
    the compiled loops (default: when ``fara_gym.kernels.backend()`` is numba).
    """

    def __init__(self, config: Any, dt: float, torque_limit: NDArray, compiled: bool | None = None) -> None:
        self.p = residual_params(config, dt)
        self.struct = as_struct(self.p)
        self.scale = config.scale_vector
        self.floor = np.asarray(config.gate_floor, dtype=np.float64) * np.ones(3)
        self.action_weight = config.action_penalty
        self.torque_limit = torque_limit
        self.last = np.zeros(torque_limit.shape)
        self.compiled = backend() == "numba" if compiled is None else compiled

    def gated(self, obs: NDArray, a: NDArray) -> tuple[NDArray, NDArray, int]:
        """scale·a gated (n, 3) [N·m], the zero rows (n,) and their count."""
        n = obs.shape[0]
        if self.compiled:
            res, zero = np.empty((n, 3)), np.empty(n, dtype=bool)
            count = gate_kernel(obs, a, self.scale, self.floor, self.struct, res, zero)
            return res, zero, count
        res, g = residual_gate(self.scale * a, obs[:, OBS.q] - obs[:, OBS.q_ref], self.floor, self.p)
        g = np.broadcast_to(g, res.shape)
        zero = zero_row(obs[:, _TIME], g[:, 0], g[:, 1], g[:, 2], self.p)
        return res, zero, int(zero.sum())

    def action(self, obs: NDArray, a: NDArray, base_tau: NDArray, live: NDArray, all_live: bool,
               mapping: Callable[[NDArray, NDArray, NDArray | None], NDArray]) -> NDArray:
        """The env's normalised action (n, 3) for observations (n, 19), clipped agent
        actions (n, 3) and base torques (n, 3) [N·m]; ``mapping(obs, res, zero)`` applies
        the residual space to the rows not in ``zero`` (None: every row). The filter's
        memory is kept for the ``live`` rows (every row when ``all_live``)."""
        res, zero, count = self.gated(obs, a)
        n = obs.shape[0]
        if count < n:  # every row zero: nothing to map
            res = mapping(obs, res, zero if count else None)
        if self.compiled:
            action = np.empty((n, 3))
            torque_kernel(res, zero, count > 0, self.last, live, all_live, base_tau,
                          self.torque_limit, self.struct, action)
            return action
        if count:
            res = np.where(zero[:, None], 0.0, res)
        res = low_pass(res, self.last, self.p)
        if all_live:
            self.last[:] = res
        else:
            self.last[live] = res[live]
        return unit_torque(base_tau, res, self.torque_limit)

    def reward(self, reward: NDArray, tracking_error: NDArray, terminated: NDArray, penalty: NDArray) -> NDArray:
        """The shaped reward (n,) of one physics step (the numpy path of ``shaping_kernel``)."""
        if not self.p.shaping:
            return reward
        logs = log_error(tracking_error)
        return shaped_reward(reward, penalty, logs[:, 0], logs[:, 1], logs[:, 2], terminated, self.p)

    def hidden(self, obs: NDArray, inside: NDArray | None = None) -> NDArray:
        """The base controller's input: a copy of ``obs`` (n, 19) with the residual taken
        off the applied torque for the ``inside`` rows (None: every row)."""
        obs = obs.copy()
        rows = slice(None) if inside is None else inside
        obs[rows, OBS.torque] = hidden_torque(obs[rows, OBS.torque], self.last[rows])
        return obs


# ---------------------------------------------------------------------- compiled loops
@njit
def gate_kernel(obs, a, scale, floor, p_struct, res, zero):  # pragma: no cover - compiled
    """``Composition.gated`` for every arm: res (n, 3) and zero (n,) out; returns the
    number of zero rows."""
    p = p_struct[0]
    count = 0
    for i in range(obs.shape[0]):
        r0, g0 = residual_gate(scale[0] * a[i, 0], obs[i, _Q] - obs[i, _QREF], floor[0], p)
        r1, g1 = residual_gate(scale[1] * a[i, 1], obs[i, _Q + 1] - obs[i, _QREF + 1], floor[1], p)
        r2, g2 = residual_gate(scale[2] * a[i, 2], obs[i, _Q + 2] - obs[i, _QREF + 2], floor[2], p)
        res[i, 0], res[i, 1], res[i, 2] = r0, r1, r2
        z = zero_row(obs[i, _TIME], g0, g1, g2, p)
        zero[i] = z
        count += z
    return count


@njit
def torque_kernel(res, zero, any_zero, last, live, all_live, base_tau, torque_limit, p_struct,
                  action):  # pragma: no cover - compiled
    """The rest of ``Composition.action``: zero rows, filter (``last`` updated for the
    live rows) and the normalised action (n, 3) out."""
    p = p_struct[0]
    for i in range(res.shape[0]):
        zi = any_zero and zero[i]
        keep = all_live or live[i]
        for j in range(3):
            r = low_pass(0.0 if zi else res[i, j], last[i, j], p)
            if keep:
                last[i, j] = r
            action[i, j] = unit_torque(base_tau[i, j], r, torque_limit[i, j])


@njit
def shaping_kernel(reward, logs, term, trunc, penalty, p_struct, total, tracking_error, applied,
                   errors_j, torques_j, obs, last, hide, hidden, ended):  # pragma: no cover - compiled
    """One physics step's rewards added to ``total`` (n,), its errors and torques copied
    to ``errors_j``/``torques_j``, ``ended`` (n,) := term | trunc and (``hide``) ``hidden``
    (n, 19) := ``Composition.hidden(obs)``, for every arm (all live). ``logs``:
    ``log_error`` of the tracking errors. Returns whether some arm ended."""
    p = p_struct[0]
    any_ended = False
    for i in range(reward.shape[0]):
        total[i] += shaped_reward(reward[i], penalty[i], logs[i, 0], logs[i, 1], logs[i, 2], term[i], p)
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
                hidden[i, _TORQUE + j] = hidden_torque(obs[i, _TORQUE + j], last[i, j])
    return any_ended
