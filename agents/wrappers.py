"""The agent's view of the arm, as small Gymnasium wrappers that each do one thing.

``wrap_agent_env(env, mode, config)`` stacks them on a ``FaraAT2-v0`` env (inner to outer):

1. ``ResidualAction`` (residual mode): τ = τ_base + M(q) · (g · scale · a) at every 1 kHz
   physics step, τ_base from the base controller (default AFxTSMC, named by a string), an
   optional error gate g and the ``residual_space`` map M (identity in torque space).
   ``TorqueAction`` (pure mode): τ = scale · a; no base controller.
2. ``RewardShaping``: −w_a Σa² and −w_log Σ log10(1 + |e1|/1e-7) added to every physics
   step's reward (left out of the stack when both weights are 0).
3. ``ActionRepeat``: the agent's action held for ``action_repeat`` physics steps, rewards
   summed, every physics step's error and torque in ``info["substeps"]`` (so metrics are
   computed at 1 kHz exactly as for a controller).
4. ``AgentObservation``: the agent's observation (float32, (OBS_DIM_AGENT,) = 20): the
   tracking error e1 ×100 and its log-scaled magnitude sign(e)·log10(1 + |e|/1e-7)/8
   (which resolves 1e-7 rad as well as 1e-1), ė1 ×10, q, q̇, the base torque / scale
   (zeros in pure mode), and sin, cos of the time at 1 rad/s; ``features="no_time"``:
   (18,) without the two time features, so a policy cannot key on the episode clock (the
   paper's disturbance and reference are functions of time).

The arithmetic of 1, 2 and 4 is ``agents.composition``'s, run for a batch of one arm (as
``agents.vector_residual`` runs it for N). Every wrapper records its constructor arguments
(``gymnasium.utils.RecordConstructorArgs``, plain values only), so ``env.spec`` recreates the stack and Gymnasium's ``check_env`` runs
on it. The base controller's state lives in ``ResidualAction``, one slot (this env), and
restarts with the episode.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import RecordConstructorArgs
from numpy.typing import ArrayLike, NDArray

from agents.composition import (FEATURE_DIMS, LOG_ERROR_FLOOR, OBS_DIM_AGENT, Composition, action_penalty,
                                agent_features, log_error, log_term, map_residual, residual_params,
                                shaped_reward)
from agents.config import MODES, ResidualConfig
from fara_gym.spaces import OBS, torque_to_action
from fara_gym.validation import check_choice, check_int

__all__ = ["FEATURE_DIMS", "LOG_ERROR_FLOOR", "OBS_DIM_AGENT", "ActionRepeat", "AgentObservation",
           "ResidualAction", "RewardShaping", "TorqueAction", "agent_features", "wrap_agent_env"]
_ONE = np.ones(1, dtype=bool)


def _agent_action(action: ArrayLike) -> NDArray:
    """A finite (3,) action clipped to [-1, 1] (float64); ``ValueError`` otherwise."""
    if type(action) is np.ndarray and action.dtype == np.float64 and action.shape == (3,) \
            and np.abs(action).max() <= 1.0:  # already an agent action (NaN fails the test)
        return action
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"action must be a finite array of shape (3,), got {action!r}")
    return np.clip(a, -1.0, 1.0)


def _scale_vector(scale: Any) -> NDArray:
    """``scale`` (a number or 3) as (3,) [N·m], each finite and > 0 (``ResidualConfig``'s rule)."""
    return ResidualConfig(scale=scale).scale_vector


def _unit_box() -> gym.spaces.Box:
    return gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)


class TorqueAction(gym.ActionWrapper, RecordConstructorArgs):
    """Pure RL: a ∈ [-1, 1]³ is the torque scale · a [N·m]. ``base_torque`` is 0 (no base)."""

    def __init__(self, env: gym.Env, scale: float | list[float] = 20.0) -> None:
        RecordConstructorArgs.__init__(self, scale=scale)
        gym.ActionWrapper.__init__(self, env)
        self.scale = _scale_vector(scale)
        self.torque_limit = np.asarray(env.unwrapped.torque_limit, dtype=np.float64)
        self.action_space = _unit_box()
        self.base_torque = np.zeros(3)

    def action(self, action: ArrayLike) -> NDArray:
        return torque_to_action(self.scale * _agent_action(action), self.torque_limit)


class ResidualAction(gym.Wrapper, RecordConstructorArgs):
    """Residual RL: τ = τ_base + M(q)·(g·scale·a) at every physics step (module docstring).

    Args:
        env: a ``FaraAT2-v0`` env (its ``unwrapped`` model and limits are read).
        base: the base controller's name in ``controllers.METHODS`` ("A4" = AFxTSMC).
        scale: residual torque per unit action [N·m] (scalar or 3 values); in
            ``"acceleration"`` space [rad/s²].
        gate_error: if set [rad], the residual of joint i is multiplied by
            g_i = min(1, |e1_i| / gate_error): where the base controller already tracks
            below ``gate_error`` the residual fades out proportionally, so its precision
            is not traded away (docs/rl_results.md); None applies it everywhere.
        hide_residual: the base controller is told that its own torque τ_base was applied
            (the observation's torque field is replaced), so its disturbance observer counts
            the residual as part of the lumped disturbance D and cancels whatever of it is
            slow. A residual then acts only where it changes faster than the observer
            follows. False: the base controller sees the applied torque, residual included.
        residual_space: ``"torque"``: the residual is scale · a [N·m]; ``"acceleration"``:
            Ŵ(q) · (scale · a) with Ŵ the nominal inertia; ``"decoupled"``:
            Ŵ(q) · diag(Ŵ(q)⁻¹) · r with r = scale · a [N·m]: each joint is accelerated by
            (W⁻¹)_ii · r_i, exactly as the torque r_i accelerates it in the coupled arm, and
            (through Ŵ ≈ W) the other joints not at all. The diagonal of W⁻¹, not 1/W_ii,
            keeps the torque residual's authority ((W⁻¹)_ii · W_ii is 2.0–2.5 on joints 2–3
            along the paper's reference). In torque space a joint-3 residual that speeds up
            joint 3's transient slows joint 2's through W_23 (docs/rl_results.md).
        gate_floor: a dead band [rad] below the gate, scalar or one per joint (needs
            ``gate_error``, the ramp's width): g_i = clip((|e1_i| − gate_floor_i) / gate_error,
            0, 1), so the residual of joint i is exactly 0 while |e1_i| ≤ gate_floor_i. 0 is
            the proportional gate.
        active_after_s: the residual is exactly 0 before this simulated time [s]. With
            ``gate_floor`` it bounds the residual by construction: in an episode where the
            base controller alone keeps every joint within ``gate_floor`` from
            ``active_after_s`` on, the residual is 0 at every step, so the run *is* the
            base controller's, bit for bit (tested), and cannot be worse on any metric.
        residual_filter_s: time constant [s] of a first-order low-pass filter on the
            residual torque (after gate and mapping), at every physics step; 0 = none. The
            joints are coupled and the nominal model is not the plant, so a residual on one
            joint leaks into the others; the base controller's observer cancels a slow leak
            but not the 100 Hz steps of a held action. The filter starts at 0 and stays
            exactly 0 while the gate is closed, so the bound above still holds.
        restoring_only: keep r_i only where it pushes joint i toward its reference
            (r_i · e1_i ≤ 0, before the mapping of ``residual_space``), else 0.

    ``base_torque`` (3,) [N·m] is the base controller's torque for the current observation.
    """

    def __init__(self, env: gym.Env, base: str = "A4", scale: float | list[float] = 20.0,
                 gate_error: float | None = None, hide_residual: bool = False,
                 residual_space: str = "torque", gate_floor: float | list[float] = 0.0, active_after_s: float = 0.0,
                 residual_filter_s: float = 0.0, restoring_only: bool = False) -> None:
        RecordConstructorArgs.__init__(self, base=base, scale=scale, gate_error=gate_error,
                                       hide_residual=hide_residual, residual_space=residual_space,
                                       gate_floor=gate_floor, active_after_s=active_after_s,
                                       residual_filter_s=residual_filter_s, restoring_only=restoring_only)
        gym.Wrapper.__init__(self, env)
        from controllers import METHODS

        self.config = ResidualConfig(base=base, scale=scale, gate_error=gate_error, hide_residual=hide_residual,
                                     residual_space=residual_space, gate_floor=gate_floor,
                                     active_after_s=active_after_s, residual_filter_s=residual_filter_s,
                                     restoring_only=restoring_only)
        self.base = METHODS[base].from_env(env)
        self._nominal = env.unwrapped.nominal_model
        self.torque_limit = np.asarray(env.unwrapped.torque_limit, dtype=np.float64)
        self._composition = Composition(self.config, env.unwrapped.dt, self.torque_limit[None])
        self.action_space = _unit_box()
        self.base_torque = np.zeros(3)
        self._obs: NDArray | None = None
        self._start = True

    @property
    def scale(self) -> NDArray:
        """(3,) the residual per unit action [N·m] (``"acceleration"``: [rad/s²])."""
        return self._composition.scale

    @property
    def gate_floor(self) -> NDArray:
        """(3,) the gate's dead band per joint [rad]."""
        return self._composition.floor

    @property
    def _last_residual(self) -> NDArray:
        """The residual torque (3,) [N·m] applied at the last physics step."""
        return self._composition.last[0]

    def _base_torque(self, obs: NDArray) -> NDArray:
        if self.config.hide_residual and not self._start:
            # The base controller's own command (bit for bit when the residual is zero).
            obs = self._composition.hidden(obs[None])[0]
        action, _ = self.base.predict(obs[None], episode_start=np.array([self._start]))
        self._start = False
        return action[0] * self.torque_limit

    def _map(self, obs: NDArray, res: NDArray, zero: NDArray | None) -> NDArray:
        return map_residual(self.config.residual_space, self._nominal, obs[:, OBS.q], res)

    def residual(self, obs: NDArray, a: NDArray) -> NDArray:
        """The residual torque (3,) [N·m] for observation ``obs`` and clipped action ``a``,
        before the filter."""
        res, _, count = self._composition.gated(obs[None], np.asarray(a, dtype=np.float64)[None])
        return np.zeros(3) if count else self._map(obs[None], res, None)[0]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs, self._start = obs, True
        self._composition.last[:] = 0.0
        self.base_torque = self._base_torque(obs)
        return obs, info

    def step(self, action: ArrayLike):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        unit = self._composition.action(self._obs[None], _agent_action(action)[None], self.base_torque[None],
                                        _ONE, True, self._map)
        obs, reward, terminated, truncated, info = self.env.step(unit[0])
        self._obs = obs
        if not (terminated or truncated):
            # Computed now, for the observation the agent is about to see (its features
            # include it) and for the next step; not on a final observation.
            self.base_torque = self._base_torque(obs)
        return obs, reward, terminated, truncated, info


class RewardShaping(gym.Wrapper, RecordConstructorArgs):
    """Adds −action_penalty·Σa² and −log_error_weight·Σ_i log10(1 + |e1_i|/1e-7) to each step.

    a is the (clipped) action this wrapper receives; e1 is ``info["tracking_error"]``. The
    env's −w_pos Σe² cannot tell 1e-7 rad from 1e-4 (both ≈ 0); the log term charges every
    decade alike, so an agent that spoils a precise joint pays for it. Components are in
    ``info["reward_action_penalty"]`` and ``info["reward_log_error"]``.
    """

    def __init__(self, env: gym.Env, action_penalty: float = 0.0, log_error_weight: float = 0.0,
                 termination_penalty: float = 0.0) -> None:
        RecordConstructorArgs.__init__(self, action_penalty=action_penalty, log_error_weight=log_error_weight,
                                       termination_penalty=termination_penalty)
        gym.Wrapper.__init__(self, env)
        config = ResidualConfig(action_penalty=action_penalty, log_error_weight=log_error_weight,
                                termination_penalty=termination_penalty)
        self.action_penalty = config.action_penalty
        self._params = residual_params(config, env.unwrapped.dt)

    def step(self, action: ArrayLike):
        a = _agent_action(action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        penalty = float(action_penalty(a[None], self.action_penalty)[0])
        logs = log_error(info["tracking_error"])
        log_part = float(log_term(logs[0], logs[1], logs[2], self._params))
        info = dict(info, reward_action_penalty=penalty, reward_log_error=log_part)
        total = shaped_reward(reward, penalty, logs[0], logs[1], logs[2], terminated, self._params)
        return obs, float(total), terminated, truncated, info


class ActionRepeat(gym.Wrapper, RecordConstructorArgs):
    """Holds each action for ``action_repeat`` steps (fewer if the episode ends), sums the
    rewards and returns every step's ``tracking_error`` and ``applied_torque`` as
    ``info["substeps"]`` arrays (n, 3); the other info entries are the last step's."""

    def __init__(self, env: gym.Env, action_repeat: int = 10) -> None:
        RecordConstructorArgs.__init__(self, action_repeat=action_repeat)
        gym.Wrapper.__init__(self, env)
        self.action_repeat = check_int("action_repeat", action_repeat, 1)

    def step(self, action: ArrayLike):
        total, errors, torques = 0.0, [], []
        if isinstance(action, np.ndarray) and action.dtype == np.float32:
            # SB3's float32 action, widened once (exactly) rather than at every repeated step.
            action = action.astype(np.float64)
        for _ in range(self.action_repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += reward
            errors.append(info["tracking_error"])
            torques.append(info["applied_torque"])
            if terminated or truncated:
                break
        info = dict(info, substeps={"tracking_error": np.array(errors),
                                    "applied_torque": np.array(torques)})
        return obs, total, terminated, truncated, info


class AgentObservation(gym.ObservationWrapper, RecordConstructorArgs):
    """The env's (19,) observation → the agent's (20,) float32 features (``agent_features``),
    with the base torque read from the action wrapper below (``base_torque``)."""

    def __init__(self, env: gym.Env, scale: float | list[float] = 20.0, features: str = "full") -> None:
        RecordConstructorArgs.__init__(self, scale=scale, features=features)
        gym.ObservationWrapper.__init__(self, env)
        self.scale = _scale_vector(scale)
        self.features = check_choice("features", features, tuple(FEATURE_DIMS))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(FEATURE_DIMS[features],),
                                                dtype=np.float32)

    def observation(self, observation: NDArray) -> NDArray:
        return agent_features(observation, self.env.get_wrapper_attr("base_torque"), self.scale, self.features)


def wrap_agent_env(env: gym.Env, mode: str, config: ResidualConfig | None = None) -> gym.Env:
    """The agent's stack on ``env`` (a ``FaraAT2-v0`` env) for ``mode`` ("residual"/"pure")."""
    config = config or ResidualConfig()
    check_choice("mode", mode, MODES)
    scale = config.to_dict()["scale"]
    if mode == "residual":
        env = ResidualAction(env, base=config.base, scale=scale, gate_error=config.gate_error,
                             hide_residual=config.hide_residual, residual_space=config.residual_space,
                             gate_floor=config.to_dict()["gate_floor"], active_after_s=config.active_after_s,
                             residual_filter_s=config.residual_filter_s, restoring_only=config.restoring_only)
    else:
        env = TorqueAction(env, scale=scale)
    if config.action_penalty or config.log_error_weight or config.termination_penalty:
        env = RewardShaping(env, config.action_penalty, config.log_error_weight, config.termination_penalty)
    env = ActionRepeat(env, config.action_repeat)
    return AgentObservation(env, scale=scale, features=config.features)
