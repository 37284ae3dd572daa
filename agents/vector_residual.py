"""Residual (or pure) RL over the native vector env: the base controller batched over N arms.

``ResidualVectorEnv`` is the agent's wrapper stack (``agents.wrappers.wrap_agent_env``:
``ResidualAction``/``TorqueAction``, ``RewardShaping``, ``ActionRepeat``,
``AgentObservation``) for a whole ``FaraAT2VectorEnv``: the same composition
τ = τ_base + M(q)·(g·scale·a) (or τ = scale·a in pure mode), reward terms and agent
observation (``agents.composition``, which that stack runs for one arm), the same action
repeat, but one base-controller ``predict`` for all N arms per physics step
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

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from numpy.typing import ArrayLike, NDArray

from agents.composition import (FEATURE_DIMS, Composition, action_penalty, agent_features, log_error,
                                map_residual, shaping_kernel)
from agents.config import MODES, ResidualConfig
from fara_gym.kernels import INFO
from fara_gym.spaces import OBS
from fara_gym.validation import check_choice

_ERROR, _TORQUE = INFO.slice("tracking_error"), INFO.slice("applied_torque")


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


@dataclass
class _AgentStep:
    """The running sums and records of one agent step (``action_repeat`` physics steps)."""

    a: NDArray  # (n, 3) the clipped agent actions
    penalty: NDArray  # (n,) −w Σa²
    live: NDArray  # (n,) arms still in their episode
    total: NDArray  # (n,) summed rewards
    terminated: NDArray
    truncated: NDArray
    errors: NDArray  # (repeat, n, 3), NaN after an arm's end
    torques: NDArray
    ended: NDArray  # (n,) the arms that ended at this physics step
    all_live: bool = True  # live.all(), kept as a flag: it only changes when an arm ends
    info: dict | None = None
    early_ends: list = field(default_factory=list)  # (arms, info) of ends before the last step


class ResidualVectorEnv(VectorEnv):
    """The agent's view of N arms (``agents.wrappers.wrap_agent_env``'s stack, batched).

    Args:
        venv: a ``FaraAT2VectorEnv`` (its autoreset mode must be ``DISABLED``: this env
            decides when an arm is reset).
        mode: "residual" or "pure"; config: the ``ResidualConfig`` (default options).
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

        check_choice("mode", mode, MODES)
        config = config or ResidualConfig()
        inner = venv.unwrapped
        if inner.autoreset_mode != AutoresetMode.DISABLED:
            raise ValueError("ResidualVectorEnv needs a FaraAT2VectorEnv with "
                             f"autoreset_mode=DISABLED, got {inner.autoreset_mode}")
        self.venv, self.inner, self.mode, self.config = venv, inner, mode, config
        self.num_envs = n = inner.num_envs
        self.action_repeat, self.scale = config.action_repeat, config.scale_vector
        self.hide_residual, self.features = config.hide_residual, config.features
        # (n, 3): fixed, as the arms' observation bounds (FaraAT2VectorEnv's episode_options).
        self.torque_limit = np.stack([a.torque_limit for a in inner.arms])
        self._composition = Composition(config, float(inner.dt), self.torque_limit)
        self._base_factory = base_factory or METHODS[config.base].from_env
        # Arms whose nominal model can change at their resets (a new episode drawn per
        # reset): every base controller keeps a slot for every arm, so an arm changes
        # group at its reset without moving any controller state (_regroup).
        self._dense = bool(getattr(inner, "redraws_arms", False))
        self._keys: list[tuple] | None = None
        self._by_key: dict[tuple, Any] = {}
        self._regroup()
        dim = FEATURE_DIMS[self.features]
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(n, 3), dtype=np.float32)
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(n, dim), dtype=np.float32)
        self._obs = np.zeros((n, 19))
        self._base_tau = np.zeros((n, 3))
        self._start = np.ones(n, dtype=bool)
        self._every = np.ones(n, dtype=bool)  # the write mask of a call for every arm
        self._every.flags.writeable = False
        self._no_hidden = np.empty((0, 19))  # shaping_kernel's unused output (typed as arrays)
        # The vector env itself (no wrapper of it to honour): its physics steps are taken
        # with FaraAT2VectorEnv.substep (the same step, its info built only when returned).
        self._direct = venv is inner and hasattr(inner, "substep")

    @property
    def _compiled(self) -> bool:
        return self._composition.compiled

    @_compiled.setter
    def _compiled(self, value: bool) -> None:
        self._composition.compiled = value

    @property
    def _last_residual(self) -> NDArray:
        """(n, 3) the residual torques [N·m] applied at the last physics step."""
        return self._composition.last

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
        ``obs`` (``agents.composition.shaping_kernel``), for no arm at an episode start.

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
            obs = self._composition.hidden(obs, None if not self._start.any() else ~self._start)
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

    def _map(self, obs: NDArray, res: NDArray, zero: NDArray | None) -> NDArray:
        """``res`` (n, 3) mapped through each arm's nominal mass matrix (``map_residual``),
        for the rows not in ``zero`` (None: every row; the others are left to the caller)."""
        space = self.config.residual_space
        if space == "torque":
            return res
        if self._one_group and zero is None:  # whole arrays, no gather or scatter
            return map_residual(space, self._group_models[0], obs[:, OBS.q], res)
        out = np.zeros_like(res)
        for idx, model in zip(self._groups, self._group_models):  # Ŵ of each group's arms
            if zero is not None:
                idx = idx[~zero[idx]]
                if idx.size == 0:
                    continue
            out[idx] = map_residual(space, model, obs[idx][:, OBS.q], res[idx])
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
        return agent_features(self._obs, self._base_tau, self.scale, self.features), info

    def step(self, actions: ArrayLike):
        run = self._begin(actions)
        obs = self._obs.copy()
        for j in range(self.action_repeat):
            new_obs, reward, term, trunc, run.info, error, applied = self._physics(self._env_action(obs, run))
            obs, hidden, any_ended = self._record(run, j, obs, new_obs, reward, term, trunc, error, applied)
            if any_ended:
                run.terminated |= run.ended & term
                run.truncated |= run.ended & trunc
                run.live &= ~run.ended
                run.all_live = False
            last = j == self.action_repeat - 1 or (any_ended and not run.live.any())
            if run.info is None and (any_ended or last):
                run.info = self.inner.substep_info(term)
            if last:
                break
            if any_ended:
                run.early_ends.append((run.ended, run.info))
                run.ended = np.empty(self.num_envs, dtype=bool)  # the one kept is not written again
            self._base_torque(obs, None if run.all_live else run.live,
                              hidden if run.all_live and not self._start.any() else None)
        return self._finish(run, obs)

    def _begin(self, actions: ArrayLike) -> _AgentStep:
        """The agent step's records, from the agents' actions (n, 3) clipped to [-1, 1]."""
        n, repeat = self.num_envs, self.action_repeat
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (n, 3) or not np.all(np.isfinite(a)):
            raise ValueError(f"actions must be a finite array of shape ({n}, 3), got {actions!r}")
        a = np.clip(a, -1.0, 1.0)
        return _AgentStep(a=a, penalty=action_penalty(a, self.config.action_penalty),
                          live=np.ones(n, dtype=bool), total=np.zeros(n),
                          terminated=np.zeros(n, dtype=bool), truncated=np.zeros(n, dtype=bool),
                          errors=np.full((repeat, n, 3), np.nan), torques=np.full((repeat, n, 3), np.nan),
                          ended=np.empty(n, dtype=bool))

    def _env_action(self, obs: NDArray, run: _AgentStep) -> NDArray:
        """The env's normalised actions (n, 3) of this physics step."""
        if self.mode != "residual":
            return (self.scale * run.a) / self.torque_limit
        return self._composition.action(obs, run.a, self._base_tau, run.live, run.all_live, self._map)

    def _physics(self, action: NDArray) -> tuple:
        """One physics step of every arm: (obs, reward, terminated, truncated, info, tracking
        errors, applied torques). The vector env itself steps without building the info
        dict of every step (None: read from its core's columns, built only when returned)."""
        if self._direct:
            new_obs, reward, term, trunc, core = self.inner.substep(action)
            return new_obs, reward, term, trunc, None, core[:, _ERROR], core[:, _TORQUE]
        new_obs, reward, term, trunc, info = self.venv.step(action)
        return new_obs, reward, term, trunc, info, info["tracking_error"], info["applied_torque"]

    def _record(self, run: _AgentStep, j: int, obs: NDArray, new_obs: NDArray, reward: NDArray,
                term: NDArray, trunc: NDArray, error: NDArray, applied: NDArray):
        """One physics step added to the agent step's sums and records; returns the
        observations, the base controller's input made on the way (or None) and whether
        some arm ended."""
        composition, hidden = self._composition, None
        if composition.compiled and run.all_live:
            p = composition.p
            hide = self.mode == "residual" and self.hide_residual and self._one_group
            hidden = np.empty_like(new_obs) if hide else self._no_hidden
            any_ended = shaping_kernel(reward, log_error(error) if p.shaping else error, term, trunc,
                                       run.penalty, composition.struct, run.total, error, applied,
                                       run.errors[j], run.torques[j], new_obs, composition.last, hide,
                                       hidden, run.ended)
            hidden = hidden if hide else None
        else:
            reward = composition.reward(reward, error, term, run.penalty)
            run.ended = term | trunc
            if run.all_live:  # the common case: whole rows, no masks
                run.total += reward
                run.errors[j], run.torques[j] = error, applied
            else:
                live = run.live
                run.total[live] += reward[live]
                run.errors[j, live], run.torques[j, live] = error[live], applied[live]
                obs[live] = new_obs[live]
                run.ended &= live
                return obs, None, bool(run.ended.any())
            any_ended = bool(run.ended.any())
        if self._direct:
            return new_obs, hidden, any_ended  # a fresh array of the vector env's, no one else's
        obs[:] = new_obs
        return obs, hidden, any_ended

    def _finish(self, run: _AgentStep, obs: NDArray):
        """The agent step's returns: each arm's info of its last physics step, the ended
        arms reset (their last observation and info in ``final_obs``/``final_info``)."""
        last_info = {k: v for k, v in run.info.items() if not k.startswith("_")}
        for arms, earlier in run.early_ends:
            for key in last_info:
                last_info[key][arms] = earlier[key][arms]
        done = run.terminated | run.truncated
        last_info["substeps"] = {"tracking_error": run.errors, "applied_torque": run.torques}
        if done.any():
            # The episode's last agent observation, with the base torque of its last substep.
            final = agent_features(obs[done], self._base_tau[done], self.scale, self.features)
            final_obs = np.full(self.num_envs, None, dtype=object)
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
        features = agent_features(obs, self._base_tau, self.scale, self.features)
        return features, run.total, run.terminated, run.truncated, last_info

    def close_extras(self, **kwargs: Any) -> None:
        self.venv.close()
