"""The agent's view of the arm: a base controller at 1 kHz inside, the agent at a lower rate.

``ControllerActionWrapper`` is a Gymnasium wrapper (not an override of ``predict``), so every
SB3 algorithm, its replay buffer and ``SubprocVecEnv`` see one consistent action:

- ``mode="residual"``: τ = τ_base + M(q) · (g · scale · a), with τ_base from the base
  controller (default AFxTSMC) recomputed at every physics step, a ∈ [-1, 1]³ held for
  ``action_repeat`` steps, ``scale`` [N·m] per joint, an optional gate g and the
  ``residual_space`` map M (identity in torque space; below).
- ``mode="pure"``: τ = scale · a; no base controller.

The base controller's state lives here, one slot (this env), and restarts with the episode.
Rewards are summed over the repeated physics steps; every physics step's error and torque
are returned in ``info["substeps"]`` so that metrics (chattering, RMSE) are computed at
1 kHz exactly as for a controller.

Observation (float32, (OBS_DIM_AGENT,) = 20): the tracking error e1 ×100 and its log-scaled
magnitude sign(e)·log10(1 + |e|/1e-7)/8 (which resolves 1e-7 rad as well as 1e-1), ė1 ×10,
q, q̇, the base torque / scale (zeros in pure mode), and sin, cos of the time at 1 rad/s
(``features="full"``); ``features="no_time"`` (18,) drops the two time features, so a policy
cannot key on the episode clock (the paper's disturbance and reference are functions of
time, and an agent trained on them learns the clock rather than the error).
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from fara_gym.spaces import OBS, torque_to_action

MODES = ("residual", "pure")
RESIDUAL_SPACES = ("torque", "acceleration", "decoupled")
OBS_DIM_AGENT = 20
FEATURES = {"full": 20, "no_time": 18}  # feature set -> observation length
LOG_ERROR_FLOOR = 1e-7  # rad: the log feature is linear below, logarithmic above


def agent_features(obs: NDArray, base_torque: NDArray, scale: NDArray,
                   features: str = "full") -> NDArray:
    """The agent's observation (20,) float32 (``"no_time"``: (18,)) from the env's (19,) and
    the base torque (3,)."""
    e = obs[OBS.q] - obs[OBS.q_ref]
    ed = obs[OBS.qd] - obs[OBS.qd_ref]
    t = obs[OBS.time][0]
    log_e = np.sign(e) * np.log10(1.0 + np.abs(e) / LOG_ERROR_FLOOR) / 8.0
    parts = [100.0 * e, log_e, 10.0 * ed, obs[OBS.q], obs[OBS.qd], base_torque / scale]
    if features == "full":
        parts.append([np.sin(t), np.cos(t)])
    return np.concatenate(parts).astype(np.float32)


class ControllerActionWrapper(gym.Wrapper):
    """Residual (or pure) RL on top of a base controller; see the module docstring.

    Args:
        env: a ``FaraAT2-v0`` env (the wrapper reads ``env.unwrapped``'s model and limits).
        mode: ``"residual"`` or ``"pure"``.
        base_factory: builds the base controller from ``env`` (residual mode), e.g.
            ``AFxTSMC.from_env``.
        action_repeat: physics steps per agent step (≥ 1); 10 = a 100 Hz agent.
        scale: residual (or, in pure mode, total) torque per unit action [N·m], (3,) or scalar.
        gate_error: if set [rad], the residual of joint i is multiplied by
            g_i = min(1, |e1_i| / gate_error): where the base controller already tracks
            below ``gate_error`` the residual fades out proportionally, so its precision
            is not traded away (see docs/rl_results.md); None applies it everywhere.
        gate_floor: a dead band [rad] below the gate (needs ``gate_error``, the ramp's
            width): g_i = clip((|e1_i| − gate_floor) / gate_error, 0, 1), so the residual of
            joint i is exactly 0 while |e1_i| ≤ gate_floor. 0 is the proportional gate above.
        active_after_s: the residual is exactly 0 before this simulated time [s]. With
            ``gate_floor`` it bounds the residual by construction: in an episode where the
            base controller alone keeps every joint within ``gate_floor`` from
            ``active_after_s`` on, the residual is 0 at every step, so the run *is* the
            base controller's, bit for bit (tested), and cannot be worse on any metric.
        features: ``"full"`` or ``"no_time"`` (see the module docstring).
        residual_filter_s: time constant [s] of a first-order low-pass filter on the residual
            torque (after gate and mapping), updated at every physics step; 0 = none. The
            arm's joints are coupled and the nominal model is not the plant, so a residual
            on one joint leaks into the others; the base controller's observer cancels a
            slow leak but not the 100 Hz steps of a held action. The filter starts at 0
            and stays exactly 0 while the gate is closed, so the bound above still holds.
        termination_penalty: subtracted from the reward once when the env terminates the
            episode on divergence (≥ 0). The env's rewards are all ≤ 0, so without it an agent
            that tracks badly earns more by leaving the workspace early; pure RL needs it.
        action_penalty: reward term −w Σ a² per physics step (≥ 0), so that a residual
            that does not help costs something even where the tracking reward is flat.
        hide_residual: the base controller is told that its own torque τ_base was applied
            (the observation's torque field is replaced), so its disturbance observer counts
            the residual as part of the lumped disturbance D and cancels whatever of it is
            slow. A residual then acts only where it changes faster than the observer
            follows, and a constant offset can no longer spoil the base controller's steady
            state. False: the base controller sees the applied torque, residual included.
        residual_space: ``"torque"``: the residual is scale · a [N·m]; ``"acceleration"``:
            it is Ŵ(q) · (scale · a), scale in rad/s², with Ŵ the nominal inertia. The arm's
            shoulder and elbow are strongly coupled (W_23 ≈ 2.8 kg·m² against W_33 ≈ 1.8),
            so a torque residual meant for one joint also accelerates the other; through
            Ŵ a residual asks for an acceleration of one joint and leaves the others alone
            (as far as Ŵ ≈ W). ``"decoupled"``: it is Ŵ(q) · diag(Ŵ(q)⁻¹) · r with
            r = scale · a [N·m]: each joint is accelerated by (W⁻¹)_ii · r_i, exactly as the
            torque r_i accelerates it in the coupled arm, and (through Ŵ ≈ W) the other joints
            not at all. The diagonal of W⁻¹, not 1/W_ii, keeps the torque residual's
            authority: (W⁻¹)_ii · W_ii is 2.0–2.5 on joints 2–3 along the paper's
            reference. In torque space a joint-3 residual that speeds up joint 3's
            transient slows joint 2's through W_23 (measured in docs/rl_results.md).
        log_error_weight: reward term −w Σ_i log10(1 + |e1_i|/1e-7) per physics step
            (≥ 0). The env's −w_pos Σ e² cannot tell 1e-7 rad from 1e-4 (both ≈ 0);
            the log term charges every decade alike, so an agent that spoils a precise
            joint pays for it.
    """

    def __init__(self, env: gym.Env, mode: str = "residual",
                 base_factory: Callable[[gym.Env], Any] | None = None, action_repeat: int = 10,
                 scale: ArrayLike = 20.0, gate_error: float | None = None,
                 action_penalty: float = 0.0, log_error_weight: float = 0.0,
                 hide_residual: bool = False, residual_space: str = "torque",
                 gate_floor: float = 0.0, active_after_s: float = 0.0,
                 features: str = "full", termination_penalty: float = 0.0,
                 residual_filter_s: float = 0.0) -> None:
        super().__init__(env)
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if not (isinstance(action_repeat, (int, np.integer)) and action_repeat >= 1):
            raise ValueError(f"action_repeat must be an integer >= 1, got {action_repeat!r}")
        scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (3,)).copy()
        if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise ValueError(f"scale must be finite and > 0 N·m, got {scale}")
        if gate_error is not None and not (np.isfinite(gate_error) and gate_error > 0):
            raise ValueError(f"gate_error must be None or > 0 rad, got {gate_error!r}")
        if not (np.isfinite(action_penalty) and action_penalty >= 0):
            raise ValueError(f"action_penalty must be >= 0, got {action_penalty!r}")
        if not (np.isfinite(log_error_weight) and log_error_weight >= 0):
            raise ValueError(f"log_error_weight must be >= 0, got {log_error_weight!r}")
        if residual_space not in RESIDUAL_SPACES:
            raise ValueError(f"residual_space must be one of {RESIDUAL_SPACES}, got {residual_space!r}")
        if not (np.isfinite(gate_floor) and gate_floor >= 0):
            raise ValueError(f"gate_floor must be >= 0 rad, got {gate_floor!r}")
        if gate_floor > 0 and gate_error is None:
            raise ValueError("gate_floor > 0 needs gate_error (the width of the gate's ramp)")
        if not (np.isfinite(active_after_s) and active_after_s >= 0):
            raise ValueError(f"active_after_s must be >= 0 s, got {active_after_s!r}")
        if not (np.isfinite(termination_penalty) and termination_penalty >= 0):
            raise ValueError(f"termination_penalty must be >= 0, got {termination_penalty!r}")
        if not (np.isfinite(residual_filter_s) and residual_filter_s >= 0):
            raise ValueError(f"residual_filter_s must be >= 0 s, got {residual_filter_s!r}")
        if features not in FEATURES:
            raise ValueError(f"features must be one of {tuple(FEATURES)}, got {features!r}")
        if mode == "residual" and base_factory is None:
            raise ValueError("mode='residual' needs a base_factory (e.g. AFxTSMC.from_env)")
        self.mode = mode
        self.action_repeat = int(action_repeat)
        self.scale = scale
        self.gate_error = gate_error
        self.action_penalty = float(action_penalty)
        self.log_error_weight = float(log_error_weight)
        self.hide_residual = bool(hide_residual)
        self.residual_space = residual_space
        self.gate_floor = float(gate_floor)
        self.active_after_s = float(active_after_s)
        self.features = features
        self.termination_penalty = float(termination_penalty)
        dt = env.unwrapped.dt
        # Exact discretisation of dr/dt = (r_raw − r)/T at the physics step.
        self._filter_gain = 1.0 - np.exp(-dt / residual_filter_s) if residual_filter_s > 0 else 1.0
        self.residual_filter_s = float(residual_filter_s)
        self._nominal = env.unwrapped.nominal_model
        self.base = base_factory(env) if mode == "residual" else None
        self.torque_limit = np.asarray(env.unwrapped.torque_limit, dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(FEATURES[features],),
                                                dtype=np.float32)
        self._obs = None
        self._base_tau = np.zeros(3)
        self._last_residual = np.zeros(3)
        self._start = True

    def _base_torque(self, obs: NDArray) -> NDArray:
        if self.base is None:
            return np.zeros(3)
        if self.hide_residual and not self._start:
            # The applied torque less the residual added to it: the base controller's own
            # command (bit for bit when the residual is zero).
            obs = obs.copy()
            obs[OBS.torque] -= self._last_residual
        action, _ = self.base.predict(obs[None], episode_start=np.array([self._start]))
        self._start = False
        return action[0] * self.torque_limit

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs, self._start = obs, True
        self._last_residual = np.zeros(3)
        self._base_tau = self._base_torque(obs)
        return agent_features(obs, self._base_tau, self.scale, self.features), info

    def step(self, action: ArrayLike):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be a finite array of shape (3,), got {action!r}")
        a = np.clip(a, -1.0, 1.0)
        total, errors, torques = 0.0, [], []
        obs, terminated, truncated, info = self._obs, False, False, {}
        for _ in range(self.action_repeat):
            if self.mode == "residual":
                raw = self._residual(obs, a)
                self._last_residual = (raw if self._filter_gain == 1.0 else
                                       self._last_residual + self._filter_gain * (raw - self._last_residual))
                tau = self._base_tau + self._last_residual
            else:
                tau = self.scale * a
            obs, reward, terminated, truncated, info = self.env.step(torque_to_action(tau, self.torque_limit))
            total += reward - self.action_penalty * float(a @ a)
            if self.log_error_weight:
                total -= self.log_error_weight * float(
                    np.sum(np.log10(1.0 + np.abs(info["tracking_error"]) / LOG_ERROR_FLOOR)))
            errors.append(info["tracking_error"])
            torques.append(info["applied_torque"])
            if terminated or truncated:
                total -= self.termination_penalty if terminated else 0.0
                break
            self._base_tau = self._base_torque(obs)
        self._obs = obs
        info = dict(info, substeps={"tracking_error": np.array(errors),
                                    "applied_torque": np.array(torques)})
        return agent_features(obs, self._base_tau, self.scale, self.features), total, terminated, truncated, info

    def _residual(self, obs: NDArray, a: NDArray) -> NDArray:
        if obs[OBS.time][0] < self.active_after_s - 0.5 * self.env.unwrapped.dt:
            return np.zeros(3)
        res = self.scale * a
        if self.gate_error is not None:
            e = np.abs(obs[OBS.q] - obs[OBS.q_ref])
            if self.gate_floor > 0:
                gate = np.clip((e - self.gate_floor) / self.gate_error, 0.0, 1.0)
                if not gate.any():
                    return np.zeros(3)  # exactly 0, whatever the mapping below would round to
                res = res * gate
            else:
                res = res * np.minimum(1.0, e / self.gate_error)
        if self.residual_space == "acceleration":
            res = self._nominal.mass_matrix(obs[OBS.q]) @ res
        elif self.residual_space == "decoupled":
            w_nom = self._nominal.mass_matrix(obs[OBS.q])
            res = w_nom @ (res * np.diag(np.linalg.inv(w_nom)))
        return res
