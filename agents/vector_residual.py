"""Residual (or pure) RL over the native vector env: the base controller batched over N arms.

``ResidualVectorEnv`` is the agent's wrapper stack (``agents.wrappers.wrap_agent_env``:
``ResidualAction``/``TorqueAction``, ``RewardShaping``, ``ActionRepeat``,
``AgentObservation``) for a whole ``FaraAT2VectorEnv``: the same composition
τ = τ_base + M(q)·(g·scale·a) (or τ = scale·a in pure mode), action repeat, reward terms
and agent observation, but one base-controller ``predict`` for all N arms per physics step
(one per group of arms that share a nominal model), and one vector-env step. Arm i gives
bit for bit what that stack over a single env gives with the same seed, options and agent
actions (tested). Over a vector env whose arms draw a new episode at each reset
(``FaraAT2VectorEnv(episode_options=...)``, e.g. ``suite:train``) the groups follow the
arms' nominal models from reset to reset, and arm i gives what the per-env stack rebuilt
for each episode gives (``agents.suites.SampledEpisodeEnv``; tested).

An arm whose episode ends inside an agent step is not used for the rest of that step
(its further physics substeps are discarded) and is reset at the end of it; the episode's
last agent observation and info are in ``info["final_obs"]``/``info["final_info"]``
(Gymnasium's SAME_STEP autoreset). ``agents.sb3_vec.SB3VecEnv`` turns this into a
Stable-Baselines3 ``VecEnv``.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from numpy.typing import ArrayLike, NDArray

from agents.config import ResidualConfig
from agents.wrappers import FEATURE_DIMS, LOG_ERROR_FLOOR
from agents.residual_kernels import gate_kernel, shaping_kernel, torque_kernel
from fara_gym.kernels import INFO, backend
from fara_gym.spaces import OBS

_ERROR, _TORQUE = INFO.slice("tracking_error"), INFO.slice("applied_torque")


def agent_features_batch(obs: NDArray, base_torque: NDArray, scale: NDArray,
                         features: str = "full") -> NDArray:
    """The agent's observations (n, 20) float32 (``"no_time"``: (n, 18)) from the env's
    (n, 19) and base torques (n, 3): ``agents.wrappers.agent_features`` row by row (tested
    equal)."""
    e = obs[:, OBS.q] - obs[:, OBS.q_ref]
    ed = obs[:, OBS.qd] - obs[:, OBS.qd_ref]
    log_e = np.sign(e) * np.log10(1.0 + np.abs(e) / LOG_ERROR_FLOOR) / 8.0
    parts = [100.0 * e, log_e, 10.0 * ed, obs[:, OBS.q], obs[:, OBS.qd], base_torque / scale]
    if features == "full":
        t = obs[:, OBS.time]
        parts += [np.sin(t), np.cos(t)]
    return np.concatenate(parts, axis=1).astype(np.float32)


def _model_key(model: Any) -> tuple:
    p = model.params
    return (model.scale,) + tuple(np.ascontiguousarray(a).tobytes()
                                  for a in (p.joint_origins, p.com, p.mass, p.inertia))


# ResidualConfig options the batched stack does not implement, at the value that switches
# them off. A config that turns any of them on trains on the per-env wrapper stack
# (agents.train.build_vec_env falls back, and says so) instead of having the batch ignore it.
# Empty: every option of agents.wrappers is implemented here too (tested bit for bit).
UNBATCHED_OPTIONS: dict[str, Any] = {}


def unbatched_reason(config: ResidualConfig) -> str | None:
    """Why ``config`` cannot run as arms of one world, or None if it can (every scenario
    can, ``suite:train`` too: ``agents.sb3_vec.make_vec_env``)."""
    used = [k for k, off in UNBATCHED_OPTIONS.items() if getattr(config, k) != off]
    if used:
        return f"the batched residual stack does not implement {', '.join(used)}"
    return None


class ResidualVectorEnv(VectorEnv):
    """The agent's view of N arms; arguments as ``ControllerActionWrapper``'s.

    Args:
        venv: a ``FaraAT2VectorEnv`` (its autoreset mode must be ``DISABLED``: this env
            decides when an arm is reset).
        mode, action_repeat, scale, gate_error, action_penalty, log_error_weight,
        hide_residual, residual_space: as ``agents.wrappers.ControllerActionWrapper``.
        base_factory: builds the base controller from an object with ``nominal_model``,
            ``dt`` and ``torque_limit`` (e.g. ``AFxTSMC.from_env``); called once per
            group of arms that share a nominal model (when arms redraw their episodes:
            once per nominal model in use, again for one that returns after its group
            emptied; see ``_regroup``).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, venv: Any, mode: str = "residual", config: ResidualConfig | None = None,
                 base_factory: Callable[[Any], Any] | None = None) -> None:
        from controllers import METHODS
        from fara_gym.validation import check_choice

        from agents.config import MODES

        check_choice("mode", mode, MODES)
        config = config or ResidualConfig()
        # Refused before the env is looked at: a batch must never drop an option silently.
        used = [k for k, off in UNBATCHED_OPTIONS.items() if getattr(config, k) != off]
        if used:
            raise ValueError(f"ResidualVectorEnv does not implement {', '.join(used)}; use the "
                             f"per-env wrappers (agents.envs.make_agent_env) for them")
        inner = venv.unwrapped
        if inner.autoreset_mode != AutoresetMode.DISABLED:
            raise ValueError("ResidualVectorEnv needs a FaraAT2VectorEnv with "
                             f"autoreset_mode=DISABLED, got {inner.autoreset_mode}")
        base_factory = base_factory or METHODS[config.base].from_env
        self.venv, self.inner = venv, inner
        self.num_envs = n = inner.num_envs
        self.mode, self.action_repeat = mode, config.action_repeat
        self.scale = config.scale_vector
        self.gate_error, self.action_penalty = config.gate_error, config.action_penalty
        self.log_error_weight, self.hide_residual = config.log_error_weight, config.hide_residual
        self.termination_penalty = config.termination_penalty
        self.residual_space = config.residual_space
        # (3,) [rad]: a scalar is the same dead band on every joint (ResidualConfig's rule).
        self.gate_floor = np.asarray(config.gate_floor, dtype=np.float64) * np.ones(3)
        self.active_after_s, self.restoring_only = config.active_after_s, config.restoring_only
        self.features = config.features
        self._dt = float(inner.dt)
        # Exact discretisation of dr/dt = (r_raw − r)/T, as agents.wrappers.ResidualAction.
        self._filter_gain = (1.0 - np.exp(-self._dt / config.residual_filter_s)
                             if config.residual_filter_s > 0 else 1.0)
        # (n, 3): fixed, as the arms' observation bounds (FaraAT2VectorEnv's episode_options).
        self.torque_limit = np.stack([a.torque_limit for a in inner.arms])
        self._base_factory = base_factory
        # Arms whose nominal model can change at their resets (a new episode drawn per
        # reset): every base controller keeps a slot for every arm, so an arm changes
        # group at its reset without moving any controller state (_regroup).
        self._dense = bool(getattr(inner, "redraws_arms", False))
        self._keys: list[tuple] | None = None
        self._by_key: dict[tuple, Any] = {}
        self._regroup()
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(n, 3), dtype=np.float32)
        dim = FEATURE_DIMS[self.features]
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(n, dim), dtype=np.float32)
        self._obs = np.zeros((n, 19))
        self._base_tau = np.zeros((n, 3))
        self._last_residual = np.zeros((n, 3))
        self._start = np.ones(n, dtype=bool)
        self._every = np.ones(n, dtype=bool)  # the write mask of a call for every arm
        self._every.flags.writeable = False
        # Rows whose time is below this are zero (ResidualAction's active_after_s).
        self._t_zero = self.active_after_s - 0.5 * self._dt
        self._floor_on = bool(self.gate_floor.any())
        self._compiled = backend() == "numba"
        self._no_hidden = np.empty((0, 19))  # shaping_kernel's unused output (typed as arrays)
        # The vector env itself (no wrapper of it to honour): its physics steps are taken
        # with FaraAT2VectorEnv.substep (the same step, its info built only when returned).
        self._direct = venv is inner and hasattr(inner, "substep")

    def _regroup(self) -> None:
        """Arms that share a nominal model share one base controller (one predict per
        step): the groups of the arms' current nominal models, built at construction and
        rebuilt after a reset that changed an arm's model.

        Fixed arms: each group's controller has a slot per arm of the group. Dense
        (``self._dense``): each group's controller has a slot for every arm and is called
        with every arm's observation, its torques kept for its group's arms; the other
        slots follow arms another controller drives and are restarted (``episode_start``)
        by the reset that moves an arm into the group, as a fresh controller of the
        per-env stack starts. A controller whose group emptied is dropped, so the cost per
        step is one call per nominal model in use (the training distribution has two)."""
        arms = self.inner.arms
        keys = [_model_key(a.nominal_model) for a in arms]
        if keys == self._keys:
            return
        self._keys = keys
        groups: dict[tuple, list[int]] = {}
        for i, key in enumerate(keys):
            groups.setdefault(key, []).append(i)
        self._groups = [np.array(idx) for idx in groups.values()]
        # One group holding every arm in order (the common case): no gather or scatter.
        self._one_group = len(self._groups) == 1
        self._group_models = [arms[idx[0]].nominal_model for idx in self._groups]
        if self.mode != "residual":
            self._bases = []
            return
        self._by_key = {key: self._by_key[key] if key in self._by_key
                        else self._base_factory(arms[idx[0]]) for key, idx in groups.items()}
        self._bases = list(self._by_key.values())
        for base in self._bases:  # arms whose episode ended are carried along (see _base_torque)
            if hasattr(base, "watch_inputs"):
                base.watch_inputs = False

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """``name`` of every arm (``torque_limit``, ``nominal_model``, ``dt``, …)."""
        return self.inner.get_attr(name)

    def restore_reset_rng(self, i: int, state: dict) -> None:
        """Arm ``i``'s generator back to ``state`` (see ``FaraAT2VectorEnv``)."""
        self.inner.restore_reset_rng(i, state)

    # ------------------------------------------------------------------ base controller
    def _base_torque(self, obs: NDArray, write: NDArray | None = None,
                     hidden: NDArray | None = None) -> None:
        """One base-controller call per group for every arm; τ_base kept for ``write``
        (n,) (None: every arm). ``hidden``: the base controller's input already made from
        ``obs`` (``agents.residual_kernels.shaping_kernel``), for no arm at an episode start.

        Every arm's controller slot advances once per call, so each call must be the one
        the single-env wrapper would make for each arm still in its episode. Arms whose
        episode ended inside this agent step are carried along with their last
        observation (their slot's garbage is overwritten: the next call for them starts
        their next episode with ``episode_start``), and their τ_base is not written.
        """
        if self.mode != "residual":
            return
        if hidden is not None:
            obs = hidden
        elif self.hide_residual:
            obs = self._hidden(obs)
        if write is None:
            write = self._every
        if self._one_group and write is self._every:
            action, _ = self._bases[0].predict(obs, episode_start=self._start)
            np.multiply(action, self.torque_limit, out=self._base_tau)
            self._start[:] = False
            return
        for idx, base in zip(self._groups, self._bases):
            if self._dense:  # a slot for every arm (_regroup)
                action = base.predict(obs, episode_start=self._start)[0][idx]
            else:
                action, _ = base.predict(obs[idx], episode_start=self._start[idx])
            w = write[idx]
            self._base_tau[idx[w]] = action[w] * self.torque_limit[idx[w]]
        self._start[:] = False

    def _hidden(self, obs: NDArray) -> NDArray:
        """The base controller's input (a copy of ``obs`` (n, 19)): the applied torque less
        the residual added to it, its own command (bit for bit when the residual is zero),
        for the arms not at an episode start."""
        obs = obs.copy()
        if not self._start.any():  # the common case: every arm inside its episode
            obs[:, OBS.torque] -= self._last_residual
        else:
            inside = ~self._start
            obs[inside, OBS.torque] -= self._last_residual[inside]
        return obs

    def _shaped(self, reward: NDArray, tracking_error: NDArray, term: NDArray,
                penalty: NDArray) -> NDArray:
        """As RewardShaping: reward + (−w Σa²) + (−w' Σ log10(1 + |e|/1e-7)) + end, (n,)
        from the env's reward (n,), tracking errors (n, 3) [rad], terminations (n,) and the
        action penalty (n,)."""
        log_term = -self.log_error_weight * (
            np.log10(1.0 + np.abs(tracking_error) / LOG_ERROR_FLOOR).sum(axis=1))
        end = np.where(term, -self.termination_penalty, 0.0)
        return reward + penalty + log_term + end

    def _gate(self, obs: NDArray, a: NDArray) -> tuple[NDArray, NDArray | None]:
        """The raw residual scale·a gated, before the map (n, 3) [N·m], and the rows the
        wrapper returns as exact zeros (n,) bool (None: no such row can occur): the numpy
        reference of ``agents.residual_kernels.gate_kernel``."""
        res = self.scale * a
        zero = None
        if self.active_after_s:
            zero = obs[:, OBS.time.start] < self._t_zero
        if self.restoring_only:
            # Only the part that pushes each joint toward its reference (as ResidualAction).
            res = np.where(res * (obs[:, OBS.q] - obs[:, OBS.q_ref]) > 0.0, 0.0, res)
        if self.gate_error is not None:
            e = np.abs(obs[:, OBS.q] - obs[:, OBS.q_ref])
            if self._floor_on:
                gate = np.clip((e - self.gate_floor) / self.gate_error, 0.0, 1.0)
                closed = ~gate.any(axis=1)
                zero = closed if zero is None else zero | closed
                res = res * gate
            else:
                res = res * np.minimum(1.0, e / self.gate_error)
        return res, zero

    def _residual(self, obs: NDArray, a: NDArray) -> NDArray:
        """The raw residual torques (n, 3) [N·m]: ``ResidualAction.residual`` row by row.
        Rows that the wrapper returns as exact zeros (before ``active_after_s``; a closed
        dead-band gate on every joint) are exact zeros here too, whatever the map rounds to."""
        res, zero = self._gate(obs, a)
        if zero is not None:
            if zero.all():
                return np.zeros_like(res)  # nothing to map (the shipped design's first 1.5 s)
            if not zero.any():
                zero = None
        res = self._map(obs, res, zero)
        if zero is not None:
            res[zero] = 0.0
        return res

    def _map(self, obs: NDArray, res: NDArray, zero: NDArray | None) -> NDArray:
        """``res`` (n, 3) mapped through each arm's nominal mass matrix (the
        ``residual_space``), for the rows not in ``zero`` (None: every row; the others
        are 0). Stays numpy (cos, sin and the 3×3 inverse: numpy's SIMD and LAPACK)."""
        if self.residual_space == "torque":
            return res
        if self._one_group and zero is None:
            # Every arm mapped by the one nominal model: whole arrays, no gather or scatter
            # (row by row the same operations as the loop below).
            w_nom = self._group_models[0].mass_matrix(obs[:, OBS.q])
            if self.residual_space == "decoupled":
                res = res * np.diagonal(np.linalg.inv(w_nom), axis1=-2, axis2=-1)
            return (w_nom @ res[..., None])[..., 0]
        out = np.zeros_like(res)
        for idx, model in zip(self._groups, self._group_models):  # Ŵ of each group's arms
            if zero is not None:
                idx = idx[~zero[idx]]  # the rows set to 0 by the caller are not mapped
                if idx.size == 0:
                    continue
            w_nom = model.mass_matrix(obs[idx][:, OBS.q])
            r = res[idx]
            if self.residual_space == "decoupled":
                r = r * np.diagonal(np.linalg.inv(w_nom), axis1=-2, axis2=-1)
            out[idx] = (w_nom @ r[..., None])[..., 0]
        return out

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: Mapping[str, Any] | None = None) -> tuple[NDArray, dict[str, Any]]:
        if options and "reset_mask" in options:
            raise ValueError("ResidualVectorEnv resets its arms itself (SAME_STEP autoreset)")
        obs, info = self.venv.reset(seed=seed, options=options)
        self._regroup()
        self._obs[:] = obs
        self._start[:] = True
        self._last_residual[:] = 0.0
        self._base_torque(self._obs)
        return agent_features_batch(self._obs, self._base_tau, self.scale, self.features), info

    def step(self, actions: ArrayLike):
        n, repeat = self.num_envs, self.action_repeat
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (n, 3) or not np.all(np.isfinite(a)):
            raise ValueError(f"actions must be a finite array of shape ({n}, 3), got {actions!r}")
        a = np.clip(a, -1.0, 1.0)
        live = np.ones(n, dtype=bool)
        all_live = True  # live.all(), kept as a flag: it only changes when an arm ends
        total = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        errors = np.full((repeat, n, 3), np.nan)
        torques = np.full((repeat, n, 3), np.nan)
        # −w Σa² per physics step, as the single wrapper's float(a @ a) (a dot of 3 terms).
        shaping = bool(self.action_penalty or self.log_error_weight or self.termination_penalty)
        penalty = -self.action_penalty * (a[:, None, :] @ a[:, :, None])[:, 0, 0]
        obs = self._obs.copy()
        early_ends: list[tuple[NDArray, dict[str, Any]]] = []  # arms that ended before the last substep
        info: dict[str, Any] = {}
        # The compiled copies of the arithmetic below (agents.residual_kernels), bit for
        # bit the same: while every arm is live, and for the base controller's input only
        # when one controller serves every arm.
        fast = self._compiled
        hide_fast = fast and self.mode == "residual" and self.hide_residual and self._one_group
        ended = np.empty(n, dtype=bool)
        for j in range(repeat):
            if self.mode == "residual":
                if fast:
                    action = self._fast_action(obs, a, live, all_live)
                else:
                    res = self._residual(obs, a)
                    if self._filter_gain != 1.0:  # the low-pass of ResidualAction, from its last value
                        res = self._last_residual + self._filter_gain * (res - self._last_residual)
                    if all_live:
                        self._last_residual[:] = res
                    else:
                        self._last_residual[live] = res[live]
                    action = (self._base_tau + res) / self.torque_limit
            else:
                action = (self.scale * a) / self.torque_limit
            if self._direct:
                # The vector env's own step, without the info dict of every substep: the
                # core's info columns are read here, and the dict is built only for the
                # substeps whose info is returned (an arm's last one).
                new_obs, reward, term, trunc, core = self.inner.substep(action)
                tracking_error, applied = core[:, _ERROR], core[:, _TORQUE]
                info = None
            else:
                new_obs, reward, term, trunc, info = self.venv.step(action)
                tracking_error, applied = info["tracking_error"], info["applied_torque"]
            hidden = None
            if fast and all_live:
                # as RewardShaping: reward + (−w Σa²) + (−w' Σ log10(1 + |e|/1e-7)) + end
                logs = (np.log10(1.0 + np.abs(tracking_error) / LOG_ERROR_FLOOR) if shaping
                        else tracking_error)  # not read unshaped
                hidden = np.empty_like(new_obs) if hide_fast else self._no_hidden
                any_ended = shaping_kernel(
                    reward, logs, term, trunc, shaping, self.log_error_weight, penalty,
                    self.termination_penalty, total, tracking_error, applied, errors[j],
                    torques[j], new_obs, self._last_residual, hide_fast, hidden, ended)
                if not hide_fast:
                    hidden = None
                if self._direct:
                    obs = new_obs  # a fresh array of the vector env's, no one else's
                else:
                    obs[:] = new_obs
            else:
                if shaping:
                    reward = self._shaped(reward, tracking_error, term, penalty)
                ended = term | trunc
                if all_live:  # the common case: whole rows, no masks
                    total += reward
                    errors[j] = tracking_error
                    torques[j] = applied
                    if self._direct:
                        obs = new_obs  # a fresh array of the vector env's, no one else's
                    else:
                        obs[:] = new_obs
                else:
                    total[live] += reward[live]
                    errors[j, live] = tracking_error[live]
                    torques[j, live] = applied[live]
                    obs[live] = new_obs[live]
                    ended &= live
                any_ended = ended.any()
            if any_ended:
                terminated |= ended & term
                truncated |= ended & trunc
                live &= ~ended
                all_live = False
            last = j == repeat - 1 or (any_ended and not live.any())
            if info is None and (any_ended or last):
                info = self.inner.substep_info(term)
            if last:
                break
            if any_ended:
                early_ends.append((ended, info))
                ended = np.empty(n, dtype=bool)  # the one kept above is not written again
            self._base_torque(obs, None if all_live else live,
                              hidden if all_live and not self._start.any() else None)
        # Each arm's info of its last substep: the final substep's, patched for the arms
        # that ended before it.
        last_info = {k: v for k, v in info.items() if not k.startswith("_")}
        for arms, earlier in early_ends:
            for key in last_info:
                last_info[key][arms] = earlier[key][arms]
        done = terminated | truncated
        last_info["substeps"] = {"tracking_error": errors, "applied_torque": torques}
        if done.any():
            # The episode's last agent observation, with the base torque of its last substep.
            final = agent_features_batch(obs[done], self._base_tau[done], self.scale, self.features)
            final_obs = np.full(n, None, dtype=object)
            for row, i in enumerate(np.flatnonzero(done)):
                final_obs[i] = final[row]
            final_info = dict(last_info)
            reset_obs, _ = self.venv.reset(options={"reset_mask": done})
            self._regroup()
            obs[done] = reset_obs[done]
            self._start[done] = True
            self._last_residual[done] = 0.0
            last_info = dict(last_info, final_obs=final_obs, _final_obs=done.copy(),
                             final_info=final_info, _final_info=done.copy())
        self._obs = obs
        # The last call of this agent step for the arms still running and the first of
        # the new episode for the arms just reset: one call per group for all. Every arm
        # is now either live or just reset: its features are those of obs and τ_base.
        self._base_torque(obs)
        features = agent_features_batch(obs, self._base_tau, self.scale, self.features)
        return features, total, terminated, truncated, last_info

    def _fast_action(self, obs: NDArray, a: NDArray, live: NDArray, all_live: bool) -> NDArray:
        """The substep's normalised torques (n, 3) through the compiled copies (what the
        numpy branch of ``step`` computes, bit for bit); updates the filter's memory."""
        n = self.num_envs
        res = np.empty((n, 3))
        zero = np.empty(n, dtype=bool)
        gate = self.gate_error is not None
        count = gate_kernel(obs, a, self.scale, bool(self.active_after_s), self._t_zero,
                            self.restoring_only, gate, self.gate_error if gate else 1.0,
                            self.gate_floor, self._floor_on, res, zero)
        if count < n:  # some rows to map (all zero: nothing to map, as _residual)
            res = self._map(obs, res, zero if count else None)
        action = np.empty((n, 3))
        torque_kernel(res, zero, count > 0, self._filter_gain != 1.0, self._filter_gain,
                      self._last_residual, live, all_live, self._base_tau, self.torque_limit,
                      action)
        return action

    def close_extras(self, **kwargs: Any) -> None:
        self.venv.close()
