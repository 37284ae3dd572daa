"""The policy interface every controller shares with a Stable-Baselines3 agent.

``predict(observation, state, episode_start, deterministic) -> (action, state)`` takes one
observation ``(19,)`` or a batch ``(n_envs, 19)`` in the layout of ``fara_gym.OBS`` and
returns normalised actions of the matching shape, so that
``stable_baselines3.common.evaluation.evaluate_policy(controller, vec_env)`` runs it
unchanged. Everything a controller remembers between steps (observer states, adaptive
gains, integrals, the previous step's model terms) lives in this object, one slot per
environment. The returned ``state`` is always ``None``, as for SB3's feed-forward policies.

Episode boundaries: a slot starts a new episode when ``episode_start`` marks it *or* when
its observation's time is 0 or lower than at the slot's previous call (every episode of
``FaraAT2-v0`` starts at t = 0). So a plain ``predict(obs)`` loop, SB3's same-step
auto-reset and Gymnasium's next-step auto-reset (with ``episode_start=done``) all give the
same episodes, bit for bit. The first call after construction or ``reset()`` fixes the
number of environments; a call with another batch size is refused until ``reset()``.

The public methods (``predict``, ``reset``, ``compute_torque``, ``from_env``) are final: a
subclass implements ``_control(m, reset) -> τ`` and, as needed, the hooks ``_allocate(n)``,
``_reset(mask, m)`` and ``_compute_torque(obs, reset)`` (a compiled backend).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
import math
from typing import Any, final

import numpy as np
from numpy.typing import NDArray

from controllers.laws import as_record, as_struct
from fara_gym.kernels import njit
from fara_gym.model import RobotModel
from fara_gym.spaces import OBS, OBS_DIM
from fara_gym.validation import check_observations


@dataclass
class StepModel:
    """The nominal model and errors at the current step of a batch ``(n, ...)``.

    Attributes: q, qd [rad, rad/s]; e1 = q − q_d, e2 = q̇ − q̇_d; qdd_ref = p̈_d;
    w = Ŵ (n, 3, 3); h = ĥ = Q̂ q̇ + ĝ (n, 3) [N·m]; tau_prev: torque applied in the
    previous step (n, 3) [N·m]; time (n,) [s].
    """

    q: NDArray
    qd: NDArray
    e1: NDArray
    e2: NDArray
    qdd_ref: NDArray
    w: NDArray
    h: NDArray
    tau_prev: NDArray
    time: NDArray

    def torque(self, acceleration: NDArray) -> NDArray:
        """u = ĥ + Ŵ a: the torque that makes the nominal model accelerate by ``a`` (n, 3)."""
        return self.h + (self.w @ acceleration[..., None])[..., 0]


_TIME = OBS.time.start  # the observation's time column
# What ``_look`` compares between two calls: the time and the reference's p, ṗ, p̈.
_LOOKED = np.r_[OBS.time, OBS.q_ref, OBS.qd_ref, OBS.qdd_ref]
LOOKS = 20  # calls after construction during which the observations are looked at


def not_the_envs(before: NDArray, after: NDArray, dt: float) -> str | None:
    """Why two successive observations of the same episodes (rows of time, q_ref, qd_ref,
    qdd_ref: ``_LOOKED``) cannot be the env's, or None. The env's time advances by exactly
    ``dt`` per step (k·dt: a rounding of ~1e-16 s per second of episode, far below the
    1e-9 s allowed), and its reference moves by the integral of its velocity: Δp against
    dt·(ṗ + ṗ') / 2 within 10 % of dt·|ṗ| plus dt²·(|p̈| + |p̈'|) (the trapezoid's error
    and the discrete derivatives' half-step shift are O(dt²·|p̈|))."""
    t0, t1 = before[:, 0], after[:, 0]
    if np.any(np.abs(t1 - t0 - dt) > 1e-9):
        step = float(np.max(np.abs(t1 - t0 - dt)) + dt)
        return f"the time advanced by {step:.6g} s between two calls, not by dt = {dt:g} s"
    p0, v0, a0 = before[:, 1:4], before[:, 4:7], before[:, 7:10]
    p1, v1, a1 = after[:, 1:4], after[:, 4:7], after[:, 7:10]
    error = np.abs(p1 - p0 - dt * (v0 + v1) / 2)
    bound = 0.1 * dt * np.maximum(np.abs(v0), np.abs(v1)) + dt**2 * (np.abs(a0) + np.abs(a1)) + 1e-12
    if np.any(error > bound):
        return "the reference position does not move with the reference velocity"
    return None


@njit
def _episode_boundaries(obs, start, prev_time, reset):  # pragma: no cover - compiled
    """``predict``'s checks for a running batch, compiled: False if ``obs`` (n, 19) holds
    a NaN or inf (then nothing is written); else reset (n,) = start | (t == 0) | (t < the
    slot's previous t), prev_time (n,) [s] ← t, True."""
    for b in range(obs.shape[0]):
        for j in range(obs.shape[1]):
            if not math.isfinite(obs[b, j]):
                return False
    for b in range(obs.shape[0]):
        t = obs[b, _TIME]
        reset[b] = start[b] or t == 0.0 or t < prev_time[b]
        prev_time[b] = t
    return True


def _episode_flags(episode_start: Any, n: int) -> NDArray:
    """``episode_start`` as (n,) bool, or a ``ValueError`` naming it and the shape expected."""
    if episode_start is None:
        return np.zeros(n, dtype=bool)
    flags = np.asarray(episode_start)
    expected = "() or (1,)" if n == 1 else f"({n},)"
    if flags.shape not in (((), (1,)) if n == 1 else ((n,),)):
        raise ValueError(f"episode_start must have shape {expected} (one flag per environment "
                         f"of the observation), got shape {flags.shape}")
    if flags.dtype != np.bool_ and not np.all(np.isin(flags, (0, 1))):
        raise ValueError(f"episode_start must hold booleans (or 0/1), got {episode_start!r}")
    return flags.astype(bool).reshape(n)


def _env_attr(env: Any, name: str) -> Any:
    """``name`` of a Gymnasium env, or of the first env of an SB3/Gymnasium vector env."""
    if hasattr(env, "get_attr"):  # SB3 VecEnv or Gymnasium VectorEnv
        values = env.get_attr(name)
        return values[0]
    return getattr(getattr(env, "unwrapped", env), name)  # an env, or an EnvConfig


def _warn_if_transformed(env: Any, who: str) -> None:
    """One warning if a Gymnasium observation or action wrapper (``NormalizeObservation``,
    ``RescaleAction``, ...; not ``ClipAction``, which the env does itself) lies between
    ``env`` and the FARA-AT2 env: the controller reads raw observations and returns the
    env's normalised torques."""
    import gymnasium as gym

    found, layer = [], env
    while isinstance(layer, gym.Wrapper):
        if (isinstance(layer, (gym.ObservationWrapper, gym.ActionWrapper))
                and not isinstance(layer, gym.wrappers.ClipAction)):
            found.append(type(layer).__name__)
        layer = layer.env
    if found:
        import warnings

        warnings.warn(f"{who}.from_env: the env is behind {', '.join(found)}, which changes "
                      f"observations or actions; a controller reads the env's raw observations "
                      f"and returns its normalised torques, so build it from the bare env and "
                      f"call it outside such wrappers", RuntimeWarning, stacklevel=3)


# The template methods: never overridden (checked when a subclass is defined).
PUBLIC_METHODS = ("predict", "reset", "compute_torque", "from_env")


class ControllerPolicy(ABC):
    """Base of the model-based controllers; satisfies ``fara_gym.protocols.PolicyWithInternals``.

    Args:
        nominal_model: the controller's model of the arm (Ŵ, Q̂, ĝ).
        dt: control period [s] (the env's physics step).
        torque_limit: (3,) [N·m], the env's action scale.
        config: an instance of the subclass's ``config_class`` (its defaults if None).
    """

    config_class: type | None = None  # the subclass's frozen config dataclass
    # predict warns once on observations that cannot be the env's (``_look``); a caller
    # that feeds slots of ended episodes by design (agents.vector_residual) turns it off.
    watch_inputs: bool = True
    # The laws' record of the config (``controllers.laws.record_type``); when set, the base
    # builds ``self.params`` (what the numpy path's laws read) and ``self._struct`` (the
    # compiled step's copy) from the config and ``_derived_params()``.
    params_class: type | None = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        overridden = [name for name in PUBLIC_METHODS if name in vars(cls)]
        if overridden:
            raise TypeError(f"{cls.__name__} overrides ControllerPolicy.{overridden[0]}, a final "
                            "method; implement the hooks _control, _compute_torque, _allocate "
                            "or _reset instead")

    def __init__(self, nominal_model: RobotModel, dt: float, torque_limit: NDArray,
                 config: Any = None) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite number > 0 s, got {dt}")
        limit = np.broadcast_to(np.asarray(torque_limit, dtype=np.float64), (3,))
        if not (np.all(np.isfinite(limit)) and np.all(limit > 0)):
            raise ValueError(f"torque_limit must be finite and > 0 N·m, got {torque_limit}")
        self.nominal_model = nominal_model
        # A compiled step (numba-backed model) takes the model as these arrays, read once.
        self._compiled = nominal_model.backend == "numba"
        self._model_args = ((*nominal_model.basis_coefficients, nominal_model.scale)
                            if self._compiled else ())
        self.dt = float(dt)
        self.torque_limit = limit.copy()
        self.n_envs = 0  # 0: no episode running; the next call fixes the batch size
        self._time = np.zeros(0)  # each slot's observation time at the previous call [s]
        self._looks_left, self._seen = LOOKS, None  # see _look
        self.internals: dict[str, NDArray] = {}
        if self.config_class is not None:
            if config is not None and not isinstance(config, self.config_class):
                raise ValueError(f"config must be a {self.config_class.__name__}, "
                                 f"got {type(config).__name__}")
            self.config = config if config is not None else self.config_class()
        if self.params_class is not None:
            self.params = as_record(self.params_class, self.config, **self._derived_params())
            self._struct = as_struct(self.params)

    @final
    @classmethod
    def from_env(cls, env: Any, **kwargs: Any) -> ControllerPolicy:
        """Build from a Gymnasium env or a vectorised env (SB3 or Gymnasium), reading its
        ``nominal_model``, ``dt`` and ``torque_limit``; ``kwargs`` go to the constructor.
        Warns if ``env`` is behind a wrapper that changes observations or actions (the
        controller's are the env's own)."""
        _warn_if_transformed(env, cls.__name__)
        return cls(_env_attr(env, "nominal_model"), float(_env_attr(env, "dt")),
                   np.asarray(_env_attr(env, "torque_limit")), **kwargs)

    # ------------------------------------------------------------------ SB3 interface
    @final
    def predict(self, observation: NDArray, state: Any = None, episode_start: NDArray | None = None,
                deterministic: bool = True) -> tuple[NDArray, None]:
        """Normalised actions for one observation (19,) or a batch (n_envs, 19).

        ``episode_start``: None, or one flag per environment ((n_envs,), or a single flag
        for a single observation); a slot also restarts when its time goes back (see the
        module docstring). Raises ``ValueError`` for a wrong shape, NaN/inf, an empty batch
        or a batch size other than the running one (call ``reset()`` first).
        """
        # C-contiguous: the compiled steps take it as is.
        if type(observation) is np.ndarray and observation.dtype == np.float64:
            obs = np.ascontiguousarray(observation)
        else:  # a list, another dtype: real numbers only (a str, dict or complex refused)
            obs = check_observations("observation", observation, OBS_DIM)
        single = obs.ndim == 1
        obs = obs.reshape(1, -1) if single else obs
        if obs.ndim != 2 or obs.shape[1] != OBS_DIM:
            raise ValueError(f"observation must have shape ({OBS_DIM},) or (n_envs, {OBS_DIM}), "
                             f"got {np.shape(observation)}")
        n = obs.shape[0]
        if n == 0:
            raise ValueError(f"observation is an empty batch (shape (0, {OBS_DIM})): pass the "
                             f"observations of at least one environment")
        if (type(episode_start) is np.ndarray and episode_start.dtype == np.bool_
                and episode_start.shape == (n,)):
            start = episode_start  # the common case (a rollout's, SB3's flags): nothing to check
        else:
            start = None
        if self._compiled and self.n_envs == n and start is not None:
            # The running batch: the finiteness check and the episode boundaries below, in
            # one compiled call (it changes nothing when it finds a NaN).
            reset = np.empty(n, dtype=np.bool_)
            if not _episode_boundaries(obs, start, self._time, reset):
                raise ValueError("observation contains NaN or inf")
        else:
            if not np.isfinite(obs).all():
                raise ValueError("observation contains NaN or inf")
            if self.n_envs not in (0, n):
                raise ValueError(f"observation holds {n} environments but this controller is "
                                 f"running {self.n_envs}; call reset() before changing the batch size")
            start = _episode_flags(episode_start, n) if start is None else start
            time = obs[:, _TIME]
            if self.n_envs == 0:
                self.n_envs = n
                self._allocate(n)
                reset = np.ones(n, dtype=bool)
            else:
                # A new episode shows in the observation itself: its time restarts at 0.
                reset = start | (time == 0.0) | (time < self._time)
            self._time = time.copy()
        tau = self._compute_torque(obs, reset)  # compute_torque's check holds: n == n_envs
        if self._looks_left and self.watch_inputs:
            self._look(obs, reset)
        action = tau / self.torque_limit  # fara_gym.spaces.torque_to_action, tau is float64
        return (action[0] if single else action), None

    @final
    def reset(self) -> None:
        """Forget every environment's state; the next call starts fresh episodes (and may
        change the batch size)."""
        self.n_envs = 0
        self._seen = None  # the next batch may be another one

    @final
    def compute_torque(self, obs: NDArray, reset: NDArray) -> NDArray:
        """Torques (n, 3) [N·m] for a batch of observations (n, 19); ``reset`` (n,) marks
        the slots whose episode starts with this observation. The state must already be
        allocated for n environments (``predict`` does it)."""
        if obs.shape[0] != self.n_envs or obs.shape[0] == 0:
            raise ValueError(f"compute_torque got {obs.shape[0]} environments but the state is "
                             f"allocated for {self.n_envs}; call predict (which allocates it) first")
        return self._compute_torque(np.ascontiguousarray(obs, dtype=np.float64),
                                    np.ascontiguousarray(reset, dtype=np.bool_))

    def _look(self, obs: NDArray, reset: NDArray) -> None:
        """During the first ``LOOKS`` calls: warn once if the observations cannot be the
        env's (``not_the_envs``), e.g. behind ``NormalizeObservation``."""
        self._looks_left -= 1
        seen, self._seen = self._seen, obs[:, _LOOKED].copy()
        if seen is None or seen.shape != self._seen.shape or reset.all():
            return
        why = not_the_envs(seen[~reset], self._seen[~reset], self.dt)
        if why is not None:
            import warnings

            self._looks_left = 0
            warnings.warn(f"{type(self).__name__}.predict: these observations cannot be the "
                          f"env's ({why}); the controller's laws assume the env's raw "
                          f"observations at every physics step (no NormalizeObservation or "
                          f"other observation wrapper, one call per step), so its torques are "
                          f"not the law's here", RuntimeWarning, stacklevel=3)

    # ------------------------------------------------------------------ hooks
    def _derived_params(self) -> dict[str, Any]:
        """Values the laws read beyond the config's numeric fields (``params_class``'s
        ``derived`` names), e.g. a reading as a flag; none by default."""
        return {}

    def _allocate(self, n: int) -> None:
        """Create per-environment state arrays for ``n`` environments."""

    def _reset(self, mask: NDArray, m: StepModel) -> None:
        """Initialise the slots in ``mask`` (n,) from the episode's first observation."""

    def _compute_torque(self, obs: NDArray, reset: NDArray) -> NDArray:
        """The numpy path: the nominal model at this step, ``_reset`` of the new episodes,
        then ``_control``. A subclass with a compiled step overrides this hook."""
        m = self._step_model(obs)
        if np.any(reset):
            self._reset(reset, m)
        return self._control(m, reset)

    @abstractmethod
    def _control(self, m: StepModel, reset: NDArray) -> NDArray:
        """The control law: torques (n, 3) [N·m] at this step; sets ``self.internals``."""

    # ------------------------------------------------------------------ helpers
    def _step_model(self, obs: NDArray) -> StepModel:
        q, qd = obs[:, OBS.q], obs[:, OBS.qd]
        w, h = self.nominal_model.dynamics(q, qd)
        return StepModel(q=q, qd=qd, e1=q - obs[:, OBS.q_ref], e2=qd - obs[:, OBS.qd_ref],
                         qdd_ref=obs[:, OBS.qdd_ref], w=w, h=h, tau_prev=obs[:, OBS.torque],
                         time=obs[:, OBS.time][:, 0])


class SlidingModePolicy(ControllerPolicy):
    """A1 and A2's common frame: a sliding-mode law ``law(e1, e2, p̈_d, params) -> (s, a_eq,
    a_r)`` (accelerations, (n, 3) [rad/s²]) turned into torques through the nominal model,
    u_eq = ĥ + Ŵ a_eq and u_r = Ŵ a_r [N·m]; with a numba-backed model one call of
    ``step`` (the compiled step calling the same ``law``) does it all. A subclass names its
    ``config_class``, ``params_class`` (the law's record), ``law`` and ``step``;
    ``internals`` holds s, u_eq, u_r and the torque, each (n, 3)."""

    law: Any
    step: Any

    def _compute_torque(self, obs, reset):
        if not self._compiled:
            return super()._compute_torque(obs, reset)
        out = np.empty((4, obs.shape[0], 3))
        type(self).step(obs, *self._model_args, self._struct, out)
        return self._record(*out)

    def _control(self, m: StepModel, reset):
        s, a_eq, a_r = type(self).law(m.e1, m.e2, m.qdd_ref, self.params)
        u_eq = m.torque(a_eq)
        u_r = (m.w @ a_r[..., None])[..., 0]
        return self._record(s, u_eq, u_r, u_eq + u_r)

    def _record(self, s, u_eq, u_r, tau):
        self.internals = {"s": s, "u_eq": u_eq, "u_r": u_r, "torque": tau}
        return tau
