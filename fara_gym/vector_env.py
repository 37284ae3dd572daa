"""``FaraAT2-v0`` as a native ``gymnasium.vector.VectorEnv``: N arms in one PyBullet world.

``gym.make_vec("FaraAT2-v0", num_envs=N, vectorization_mode="vector_entry_point")``
builds a ``FaraAT2VectorEnv``. Every arm is stepped by the same core as the single env
(``fara_gym.batch.ArmBatch``), so arm i with seed s and options o follows bit for bit the
trajectory of ``FaraAT2Env(**o)`` reset with seed s, through resets and divergences.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from numpy.typing import ArrayLike, NDArray

from fara_gym.batch import ArmBatch
from fara_gym.config import DT, OPTION_NAMES, EnvConfig
from fara_gym.kernels import INFO, arm_outcome, outcome_kernel
from fara_gym.spaces import OBS_DIM
from fara_gym.validation import (SEED_MAX, ValidationError, check_int, check_keys, check_length,
                                 check_optional_seed, check_real_array, check_seed, check_vector3)

# The most arms one vector env builds: a world of 2**16 arms is ~10 GB of PyBullet bodies.
MAX_ARMS = 2**16
_STEP_KEYS = tuple(name for name, width in INFO.fields if width == 3) + (
    "reward_tracking", "reward_velocity", "reward_torque_rate", "action_clipped",
    "termination_reason")


# What an episode_options hook may set: FaraAT2Env's options.
_EPISODE_KEYS = tuple(sorted(OPTION_NAMES))


class FaraAT2VectorEnv(VectorEnv):
    """N FARA-AT2 arms tracking their references in one PyBullet world.

    Args:
        num_envs: number of arms N (≥ 1).
        max_episode_steps: truncate an arm's episode after this many steps (``make_vec``
            passes the registered 30 000); None: only ``episode_length_s`` truncates.
        autoreset_mode: Gymnasium's ``AutoresetMode`` (or its value): ``NEXT_STEP``
            (default: an arm that ended is reset by the next ``step``, which ignores its
            action and returns its first observation with reward 0), ``SAME_STEP`` (reset
            within the step that ended it; ``info["final_obs"]``/``info["final_info"]``
            hold what the episode ended with) or ``DISABLED`` (the caller resets with
            ``reset(options={"reset_mask": mask})``).
        arm_options: per-arm overrides, one mapping per arm (e.g. a scenario or a payload
            per arm) on top of ``**options``, or an arm's ``fara_gym.config.EnvConfig``.
        episode_options: None, or a callable ``(i, rng) -> (options, seed)`` called at
            each reset of arm ``i`` before anything of that reset is drawn, with ``rng``
            the arm's generator (seeded by ``reset(seed=...)``): a new episode drawn per
            reset (e.g. ``agents.suites``' training distribution), as an env that is
            rebuilt at every reset would be. ``options`` (a mapping) are the arm's options
            for that episode on top of ``**options`` and ``arm_options[i]``, validated as
            they are (or the episode's ``EnvConfig``); they may change the plant (payload:
            the arm's body is reloaded), the
            nominal model, the disturbances, the reference and the start, not the
            observation bounds (``torque_limit``, ``max_position``, ``max_velocity``: the
            spaces are fixed when the env is built). ``seed`` (int or None): the episode
            draws its random reference and initial offset from a new generator of that
            seed, as a fresh env reset with it would; None: from ``rng``.
        **options: ``FaraAT2Env`` options shared by every arm (validated the same way).

    Spaces: actions ``Box(-1, 1, (N, 3), float64)``; observations (N, 19), per-arm bounds
    as the single env's. ``info`` holds the single env's keys with a leading arm axis
    (``info["tracking_error"]`` (N, 3), ``info["reward_tracking"]`` (N,),
    ``info["termination_reason"]`` (N,) str objects), each with Gymnasium's ``_key`` mask
    of the arms that stepped. Seeds: ``reset(seed=s)`` seeds arm i with s + i (as
    ``SyncVectorEnv``), a list seeds each arm; a random reference is drawn from the arm's
    own generator at each of its resets.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 arm_options: Sequence[Mapping[str, Any]] | None = None,
                 render_mode: str | None = None,
                 episode_options: Callable[[int, np.random.Generator],
                                           tuple[Mapping[str, Any], int | None]] | None = None,
                 **options: Any) -> None:
        num_envs = check_int("num_envs", num_envs, 1, MAX_ARMS)
        if max_episode_steps is not None:  # the compiled outcome counts steps in int64
            max_episode_steps = check_int("max_episode_steps", max_episode_steps, 1, 2**62)
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode must be one of "
                             f"{[m.value for m in AutoresetMode]}, got {autoreset_mode!r}") from None
        if render_mode is not None:
            raise ValueError(f"render_mode must be None for the vector env (render one arm "
                             f"with FaraAT2Env), got {render_mode!r}")
        if arm_options is not None:
            arm_options = _check_arm_options(arm_options, num_envs)
        self.num_envs = int(num_envs)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.render_mode = None
        if episode_options is not None and not callable(episode_options):
            raise ValueError(f"episode_options must be None or a callable (i, rng) -> "
                             f"(options, seed), got {episode_options!r}")
        self._episode_options = episode_options
        self._build_arms(arm_options or [{}] * self.num_envs, options)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(self.num_envs, 3), dtype=np.float64)
        lows, highs = (np.stack(b) for b in zip(*(a.observation_bounds() for a in self.arms)))
        self.single_observation_space = gym.spaces.Box(lows.min(axis=0), highs.max(axis=0),
                                                       dtype=np.float64)
        self.observation_space = gym.spaces.Box(lows, highs, dtype=np.float64)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._started = False
        self._all = np.ones(self.num_envs, dtype=np.bool_)  # the masks when every arm stepped
        self._all.flags.writeable = False
        self._masks_all: dict[str, NDArray] = {}  # _set_masks(·, self._all)'s entries, built once
        self._set_masks(self._masks_all, self._all)
        self._no_reasons = np.full(self.num_envs, "", dtype=object)
        self._pending = False  # NEXT_STEP: some arm ended, so the next step resets it

    def _build_arms(self, per_arm: Sequence[Mapping[str, Any] | EnvConfig],
                    options: Mapping[str, Any]) -> None:
        # What an arm's episode options are put on top of (episode_options); an EnvConfig
        # in arm_options is that arm's config as it is.
        self._arm_base = [o.options() if isinstance(o, EnvConfig) else {**options, **dict(o)}
                          for o in per_arm]
        # One validated config per arm (``fara_gym.config.EnvConfig``).
        self.arms = [o if isinstance(o, EnvConfig) else EnvConfig(**base)
                     for o, base in zip(per_arm, self._arm_base)]
        self._batch = ArmBatch(self.arms, DT)
        self.dt = DT
        # Each arm generator's state at the start of its latest reset.
        self._reset_rng_states: list[dict | None] = [None] * self.num_envs

    # ------------------------------------------------------------------ properties
    def get_attr(self, name: str) -> tuple[Any, ...]:
        """``name`` of every arm's options, as ``SyncVectorEnv.get_attr`` returns it:
        ``get_attr("nominal_model")``, ``get_attr("torque_limit")``, ``get_attr("dt")``;
        ``get_attr("reset_rng_state")``: each arm generator's state at its latest reset;
        ``get_attr("render_mode")``: None (the arms render nothing)."""
        if name == "reset_rng_state":
            return tuple(self._reset_rng_states)
        if name == "render_mode":
            return (None,) * self.num_envs
        return tuple(getattr(arm, name) for arm in self.arms)

    @property
    def redraws_arms(self) -> bool:
        """True if an arm's options may change at its resets (``episode_options``)."""
        return self._episode_options is not None

    @property
    def time(self) -> NDArray:
        """Simulated time of each arm's current state (N,) [s]."""
        return self._batch.k * self.dt

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[NDArray, dict[str, Any]]:
        self._check_open("reset")
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (bool, np.bool_, str, bytes)) or not isinstance(seed, Iterable):
            # One seed: arm i gets seed + i, so the last arm's must be in range too.
            base = check_seed("seed", seed)
            if base + n - 1 > SEED_MAX:
                raise ValidationError(f"seed must be an integer in [0, {SEED_MAX - n + 1}] with "
                                 f"{n} arms (arm i is seeded seed + i), got {seed!r}")
            seeds = [base + i for i in range(n)]
            super().reset(seed=base)
        else:
            seeds = [check_optional_seed(f"seed[{i}]", s)
                     for i, s in enumerate(check_length("seed", seed, n, "seeds (or None)"))]
        mask = np.ones(n, dtype=np.bool_)
        starts: list[NDArray | None] = [None] * n
        if options is not None:
            check_keys("reset options", options, ("reset_mask", "initial_position"))
            if "initial_position" in options:
                starts = self._starts(options["initial_position"])
        if options is not None and "reset_mask" in options:
            mask = options["reset_mask"]
            if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,)
                    and mask.any()):
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},) "
                                 f"with at least one True, got {mask!r}")
            if not self._started:
                raise RuntimeError("reset() every arm once before resetting some with reset_mask")
        arms = np.flatnonzero(mask)
        rngs = [seeding.np_random(seeds[i])[0] if seeds[i] is not None or self._rngs[i] is None
                else self._rngs[i] for i in arms]
        drawn: list = [None] * len(arms)
        if self._episode_options is not None:
            # Every arm's episode drawn and validated before any arm is reset: a refused
            # one leaves every arm (episode, body, generator) as it was.
            before = [rng.bit_generator.state for rng in rngs]
            try:
                drawn = [self._draw_episode(i, rng, starts[i]) for i, rng in zip(arms, rngs)]
            except BaseException:
                for rng, state in zip(rngs, before):
                    rng.bit_generator.state = state
                raise
        self._started = True
        for i, rng, episode in zip(arms, rngs, drawn):
            self._rngs[i] = rng
            self._reset_arm(i, starts[i], episode)
        self._autoreset[mask] = False
        self._pending = bool(self.autoreset_mode == AutoresetMode.NEXT_STEP and self._autoreset.any())
        time = np.where(mask, 0.0, self.time)
        return self._batch.obs.copy(), {"time": time, "_time": mask.copy()}

    def _starts(self, value: Any) -> list[NDArray]:
        """reset(options={"initial_position": value}): (3,) for every arm or (N, 3), this
        episode's starts, each checked as the single env checks it."""
        n, name = self.num_envs, "reset options initial_position"
        try:  # one value for every joint (as the single env takes it), one row, or a row per arm
            shape = None if isinstance(value, (str, bytes, Mapping)) else np.shape(value)
        except ValueError:  # ragged: refused below, by name
            shape = None
        one = shape in ((), (3,))
        rows = np.broadcast_to(check_real_array(
            name, value, shape if one else (n, 3),
            f"real numbers of shape (), (3,) or ({n}, 3) (a row per arm)"), (n, 3))
        return [arm.check_start(check_vector3(f"{name}[{i}]", rows[i]), f"{name}[{i}]")
                for i, arm in enumerate(self.arms)]

    def step(self, actions: ArrayLike):
        self._check_open("step")
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = self._check_actions(actions)
        resetting = self._autoreset if self._pending else None  # NEXT_STEP: the arms that ended
        if resetting is not None:
            a = a.copy()
            a[resetting] = 0.0  # ignored: these arms are reset below, not stepped
        bad = self._batch.step(a)
        if bad >= 0:
            raise ValueError(f"actions[{bad}] must be finite (no NaN or inf), got {a[bad]}")
        obs, reward, terminated, truncated, any_terminated = self._outcome_observation()
        infos = self._step_info(terminated, any_terminated)
        if resetting is None:
            infos.update(self._masks_all)
        else:
            for i in np.flatnonzero(resetting):
                obs[i] = self._reset_arm(i)
            reward[resetting] = 0.0
            terminated[resetting] = truncated[resetting] = False
            for key in _STEP_KEYS:
                infos[key][resetting] = "" if key == "termination_reason" else 0
            infos["time"][resetting] = 0.0
            self._set_masks(infos, ~resetting)
            any_terminated = any_terminated and terminated.any()
        if any_terminated:  # as the single env: a run-away arm's last observation clipped
            self._clip_terminated(obs, terminated)
        done = terminated | truncated
        any_done = np.count_nonzero(done) > 0  # one C call (ndarray.any goes through Python)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and any_done:
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = obs[i].copy()
                obs[i] = self._reset_arm(i)
            final_info = {k: v.copy() for k, v in infos.items() if not k.startswith("_")}
            final_info.update({"_" + k: done.copy() for k in list(final_info)})
            infos.update(final_obs=final_obs, _final_obs=done.copy(), final_info=final_info,
                         _final_info=done.copy())
        self._autoreset = done
        self._pending = self.autoreset_mode == AutoresetMode.NEXT_STEP and any_done
        return obs, reward, terminated, truncated, infos

    # ------------------------------------------------------------------ one physics step
    def substep(self, actions: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        """``step`` without building ``info``, for a caller that composes several physics
        steps per step of its own (``agents.vector_residual.ResidualVectorEnv``): only with
        ``autoreset_mode=DISABLED``, where ``step`` resets nothing, so that ``step(a)``'s
        (obs, reward, terminated, truncated) are these, bit for bit, and its ``info`` is
        ``substep_info(terminated)`` called before the next step.

        Args:
            actions: (N, 3) normalised torques, as ``step``'s.

        Returns:
            obs (N, 19), reward (N,), terminated (N,), truncated (N,) (fresh arrays), and
            the core's info buffer (N, ``kernels.INFO.size``) [columns named by
            ``kernels.INFO``]: a view the next step overwrites (read it, do not keep it).
        """
        if self.autoreset_mode != AutoresetMode.DISABLED:
            raise RuntimeError("substep() needs autoreset_mode=DISABLED (it resets no arm)")
        self._check_open("substep")
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = self._check_actions(actions)
        bad = self._batch.step(a)
        if bad >= 0:
            raise ValueError(f"actions[{bad}] must be finite (no NaN or inf), got {a[bad]}")
        obs, reward, terminated, truncated, any_terminated = self._outcome_observation()
        if any_terminated:
            self._clip_terminated(obs, terminated)
        return obs, reward, terminated, truncated, self._batch.info

    def substep_info(self, terminated: NDArray) -> dict[str, Any]:
        """The ``info`` that ``step`` returns for the latest ``substep`` (whose
        ``terminated`` this is): fresh arrays, every arm marked as stepped."""
        infos = self._step_info(terminated, True)
        infos.update(self._masks_all)
        return infos

    def _outcome_observation(self) -> tuple[NDArray, NDArray, NDArray, NDArray, bool]:
        """obs (N, 19) (a copy of the core's, not yet clipped), reward, terminated,
        truncated (N,) of the core's latest step (fresh arrays), and whether any arm
        terminated: on the compiled backend one call (``kernels.outcome_kernel``), else
        the numpy reference (``_outcome`` and a copy)."""
        batch = self._batch
        if batch.numba:
            n = self.num_envs
            terminated, truncated = np.empty(n, dtype=np.bool_), np.empty(n, dtype=np.bool_)
            reward, obs = np.empty(n), np.empty((n, OBS_DIM))
            limit = -1 if self.max_episode_steps is None else self.max_episode_steps
            any_terminated = outcome_kernel(batch.code, batch.truncated, batch.k, limit, batch.info,
                                            batch.obs, terminated, truncated, reward, obs)
            return obs, reward, terminated, truncated, any_terminated
        terminated, truncated, reward = self._outcome()
        return batch.obs.copy(), reward, terminated, truncated, bool(terminated.any())

    def _outcome(self) -> tuple[NDArray, NDArray, NDArray]:
        """terminated, truncated, reward (N,) of the core's latest step (fresh arrays)."""
        batch = self._batch
        limit = -1 if self.max_episode_steps is None else self.max_episode_steps
        terminated, truncated = arm_outcome(batch.code, batch.truncated, batch.k, limit)
        return terminated, truncated, batch.info[:, INFO.reward].copy()

    def _step_info(self, terminated: NDArray, any_terminated: bool) -> dict[str, Any]:
        """The info fields of the core's latest step (fresh arrays), without the masks;
        ``any_terminated``: False only if no arm of ``terminated`` did (no reason to
        look up)."""
        batch = self._batch
        infos: dict[str, Any] = batch.info_dict()
        reasons = self._no_reasons.copy()  # "" for every arm, the same str object
        if any_terminated:
            for i in np.flatnonzero(terminated):
                reasons[i] = batch.reason(i)
        infos["termination_reason"] = reasons
        return infos

    def _set_masks(self, infos: dict[str, Any], stepped: NDArray) -> None:
        for key in _STEP_KEYS:
            infos["_" + key] = stepped
        infos["_time"] = self._all

    def _clip_terminated(self, obs: NDArray, terminated: NDArray) -> None:
        """As the single env: a run-away arm's last observation clipped (in ``obs``)."""
        obs[terminated] = np.clip(obs[terminated], self.observation_space.low[terminated],
                                  self.observation_space.high[terminated])

    def _reset_arm(self, i: int, q0: NDArray | None = None, episode: tuple | None = None) -> NDArray:
        # ``episode``: arm i's next episode if already drawn (``_draw_episode``), else it
        # is drawn here (episode_options).
        if self._episode_options is not None:
            state, arm, rng = episode or self._draw_episode(i, self._rngs[i], q0)
            self.arms[i] = arm
            self._batch.set_arm(i, arm)
        else:
            rng = self._rngs[i]
            state = rng.bit_generator.state
        # Recorded so that a resumed training run can redo this reset exactly
        # (agents.checkpoints reads ``get_attr("reset_rng_state")``); with episode_options
        # it is the state the episode itself is drawn from.
        self._reset_rng_states[i] = state
        return self._batch.reset_arm(i, rng, q0)

    def _draw_episode(self, i: int, rng: np.random.Generator,
                      q0: NDArray | None) -> tuple[dict, EnvConfig, np.random.Generator]:
        """Arm ``i``'s next episode (``episode_options``) drawn from ``rng`` and validated,
        nothing changed yet: (``rng``'s state before the draw, the episode's arm options,
        the generator the episode's reset draws from)."""
        state = rng.bit_generator.state
        drawn = self._episode_options(i, rng)
        if not (isinstance(drawn, tuple) and len(drawn) == 2
                and isinstance(drawn[0], (Mapping, EnvConfig))):
            raise ValueError(f"episode_options({i}, rng) must return (options mapping, seed or "
                             f"None), got {drawn!r}")
        options, seed = drawn
        # FaraAT2Env's options only (an unknown key would be its TypeError, a render_mode
        # taken silently: the vector env renders nothing).
        if not isinstance(options, EnvConfig):  # an EnvConfig is the episode's config as it is
            options = check_keys(f"episode_options({i}, rng) options", options, _EPISODE_KEYS)
        seed = check_optional_seed(f"episode_options({i}, rng) seed", seed)
        arm = (options if isinstance(options, EnvConfig)
               else EnvConfig(**{**self._arm_base[i], **options}))
        lo, hi = self.observation_space.low[i], self.observation_space.high[i]
        low, high = arm.observation_bounds()
        if not (np.array_equal(low, lo) and np.array_equal(high, hi)):
            # Every accepted episode has the built arm's bounds, so the current arm's
            # values are the ones allowed.
            now = self.arms[i]
            changed = ", ".join(f"{k}={getattr(arm, k)} (must stay {getattr(now, k)})"
                                for k in ("torque_limit", "max_position", "max_velocity")
                                if not np.array_equal(getattr(arm, k), getattr(now, k)))
            raise ValueError(f"episode_options({i}, rng) options {dict(options)!r} change the "
                             f"arm's observation bounds, which are fixed when the vector env "
                             f"is built: {changed}")
        if q0 is not None:
            arm.check_start(q0, f"reset options initial_position[{i}]")
        return state, arm, (rng if seed is None else seeding.np_random(seed)[0])

    def restore_reset_rng(self, i: int, state: dict) -> None:
        """Put arm ``i``'s generator back to ``state`` (a ``bit_generator.state``): its
        next seedless reset draws what the reset recorded with that state drew."""
        if self._rngs[i] is None:
            self._rngs[i], _ = seeding.np_random(None)
        self._rngs[i].bit_generator.state = state

    def _check_actions(self, actions: ArrayLike) -> NDArray:
        n = self.num_envs
        if (type(actions) is np.ndarray and actions.dtype == np.float64
                and actions.shape == (n, 3) and actions.flags.c_contiguous):
            return actions  # the common case; finiteness is checked by the core's step
        return check_real_array("actions", actions, (n, 3))  # complex, str, object refused

    def _check_open(self, what: str) -> None:
        if self.closed:
            raise RuntimeError(f"FaraAT2VectorEnv.{what}() after close(): the simulator is "
                               f"disconnected; make a new env")

    def __getstate__(self) -> dict[str, Any]:
        raise TypeError("a FaraAT2VectorEnv cannot be copied or pickled (its arms share one "
                        "PyBullet world); build a new one with the same arguments, or copy "
                        "a single FaraAT2Env")

    def close_extras(self, **kwargs: Any) -> None:
        self._batch.close()


def _check_arm_options(arm_options: Any, num_envs: int) -> list[dict[str, Any] | EnvConfig]:
    """``arm_options`` (any iterable of one mapping or ``EnvConfig`` per arm) as a list;
    each mapping's keys must be ``FaraAT2Env`` options (``render_mode`` is not per arm)."""
    if isinstance(arm_options, (Mapping, str, bytes)) or not isinstance(arm_options, Iterable):
        raise ValidationError(f"arm_options must be a sequence of {num_envs} mappings (one per "
                              f"arm), got {type(arm_options).__name__} {arm_options!r:.80}")
    items = list(arm_options)
    if len(items) != num_envs:
        raise ValidationError(f"arm_options must be a sequence of {num_envs} mappings (one per "
                              f"arm), got {len(items)}")
    for i, o in enumerate(items):
        if isinstance(o, EnvConfig):
            continue
        if not isinstance(o, Mapping):
            raise ValidationError(f"arm_options[{i}] must be a mapping of env options or an "
                                  f"EnvConfig, got {o!r}")
        check_keys(f"arm_options[{i}]", o, _EPISODE_KEYS)
    return [o if isinstance(o, EnvConfig) else dict(o) for o in items]
