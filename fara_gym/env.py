"""The FARA-AT2 joint-space tracking task as a Gymnasium environment."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from fara_gym.batch import INFO_ARRAYS, INFO_SCALARS, ArmBatch
from fara_gym.config import DT, MAX_TIME_S, OPTION_NAMES, EnvConfig  # noqa: F401 (MAX_TIME_S)
from fara_gym.kernels import INFO
from fara_gym.plants import DEFAULT_PLANT, PlantReading
from fara_gym.spaces import OBS
from fara_gym.validation import check_keys, check_optional_seed, check_real_array, check_vector3

# ``_info``'s layout: the (3,) fields of the core's info row come first, in INFO_ARRAYS'
# order (checked here, so a reordered INFO cannot silently mislabel a field).
_INFO_ARRAY_NAMES = tuple(name for name, _ in INFO_ARRAYS)
assert all(sl == slice(3 * i, 3 * i + 3) for i, (_, sl) in enumerate(INFO_ARRAYS))
_INFO_SCALAR_COLUMNS = tuple((name, col - 3 * len(INFO_ARRAYS)) for name, col in INFO_SCALARS)
_REWARD_COLUMN = INFO.reward - 3 * len(INFO_ARRAYS)

# What the env reads of its config by name (``env.torque_limit``, ``env.nominal_model``, …).
_CONFIG_ATTRS = frozenset(OPTION_NAMES) - {"reference"} | {"reference_kind", "model",
                                                             "nominal_model", "check_start"}
RESET_OPTIONS = ("initial_position",)


class FaraAT2Env(gym.Env):
    """Joint-space trajectory tracking with the 3-DOF SAMSUNG FARA-AT2 (Vo et al., 2025).

    ## Description
    A PyBullet model of the arm (``urdf/fara_at2.urdf``) under the paper's joint friction
    and time-varying external torques tracks a joint-space reference at a fixed 1 ms step.
    The controller's knowledge of the arm is ``nominal_model`` = (1 − mismatch) × the
    true model (``model``); both are exposed so a controller can be built from the env.
    The env is the batch of one of the shared core ``fara_gym.batch.ArmBatch`` (one
    compiled call before PyBullet's step and one after); ``fara_gym.FaraAT2VectorEnv`` is
    the batch of N and gives, per arm, exactly this env's numbers.

    ## Action Space
    ``Box(-1, 1, (3,), float64)``: torques normalised by ``torque_limit``, τ = a · τ_max.
    Normalised rather than raw N·m because every Stable-Baselines3 algorithm assumes a
    symmetric unit box (SAC/TD3 squash to it, PPO's initial noise is scaled to it);
    controllers convert with ``fara_gym.torque_to_action``. Values outside [-1, 1] are
    clipped and reported in ``info["action_clipped"]``; NaN, inf or a wrong shape raise
    ``ValueError`` and leave the simulator untouched.

    ## Observation Space
    ``Box(-inf, inf, (19,), float64)``, float64 so that errors of 1e-8 rad survive; the
    layout is ``fara_gym.OBS`` (named slices: q, qd, q_ref, qd_ref, qdd_ref, torque, time).

    ## Rewards
    ``r = reward_tracking + reward_velocity + reward_torque_rate``, each in ``info``:
    −w_pos Σ e², −w_vel Σ ė², −w_rate Σ (Δτ/τ_max)², with e = q − q_d [rad].

    ## Starting State
    q(0) = ``initial_position`` (+ optional uniform noise of ``initial_position_noise``
    rad drawn from the env's seeded generator), q̇(0) = 0, t = 0.

    ## Episode End
    Truncation: at ``episode_length_s`` (registered default 30 s, so
    ``gym.make("FaraAT2-v0", episode_length_s=31)`` runs 31 s; ``FaraAT2Env()`` built
    directly has none), or earlier by a ``TimeLimit`` if ``max_episode_steps`` is passed to
    ``gym.make``. Termination: a non-finite state, |q̇| > ``max_velocity`` or
    |q| > ``max_position``; ``info["termination_reason"]`` says which, and the last finite
    observation, clipped into ``observation_space``, is returned.

    ## Copies
    ``copy.deepcopy(env)`` and ``pickle`` rebuild the env from its arguments with its own
    PyBullet client and restore the episode's state (same next steps, bit for bit);
    ``render_mode="human"`` refuses (one GUI per process).

    ## Config
    The arguments but ``render_mode`` are validated into ``env.config``, a frozen
    ``fara_gym.config.EnvConfig``; ``env.torque_limit``, ``env.model``,
    ``env.nominal_model`` and every other option read from it.

    ## Arguments
    plant: which reading of the paper's lost minus signs the robot and task follow, a
        name of ``fara_gym.plants.PLANTS`` (default ``DEFAULT_PLANT``; ``"as_printed"``
        takes every sign as printed) or a ``PlantReading``. It fixes the CoMs
        (model and PyBullet plant), the default ``initial_position``, the ``"paper"``
        reference and the disturbance torques.
    reference: ``"paper"`` or ``"random"`` (a seeded sum of cosines per joint, new at
        every reset; see ``fara_gym.references.random_reference``).
    reference_derivatives: ``"discrete"`` (the finite differences that a semi-implicit
        Euler plant follows exactly) or ``"analytic"``.
    initial_position: (3,) [rad], default the plant's p(0). initial_position_noise: half-width [rad].
    disturbance: apply τ_d(t). disturbance_scale: multiplies τ_d (≥ 0).
    friction: apply f_r(q̇). mismatch: nominal model = (1 − mismatch) × true, in [0, 1).
    payload_mass: a point mass [kg] on link 3 at the tool height l3, above the link's CoM
        (``ArmParameters.with_payload``), that the plant has and the nominal model does
        not (0 in the paper).
    torque_limit: τ_max per joint [N·m] (scalar or (3,)).
    episode_length_s: optional truncation time [s].
    w_pos, w_vel, w_rate: reward weights (≥ 0).
    max_velocity [rad/s], max_position [rad]: divergence bounds.
    render_mode: None, ``"rgb_array"`` (headless) or ``"human"`` (PyBullet GUI).

    ## Version History
    * v0: initial version.
    """

    # One frame per step of 1 ms: what Gymnasium's RecordVideo needs to play in real time
    # (fara_gym.video.RealTimeVideo renders every k-th step instead).
    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 1000}
    dt = DT  # s, the paper's fixed step

    def __init__(
        self,
        reference: str = "paper",
        reference_derivatives: str = "discrete",
        initial_position: ArrayLike | None = None,
        initial_position_noise: float = 0.0,
        disturbance: bool = True,
        disturbance_scale: float = 1.0,
        friction: bool = True,
        mismatch: float = 0.15,
        payload_mass: float = 0.0,
        torque_limit: ArrayLike = 1000.0,
        episode_length_s: float | None = None,
        w_pos: float = 100.0,
        w_vel: float = 1.0,
        w_rate: float = 10.0,
        max_velocity: float = 50.0,
        max_position: float = 2.0 * np.pi,
        render_mode: str | None = None,
        plant: str | PlantReading = DEFAULT_PLANT,
    ) -> None:
        config = EnvConfig(
            reference=reference, reference_derivatives=reference_derivatives,
            initial_position=initial_position, initial_position_noise=initial_position_noise,
            disturbance=disturbance, disturbance_scale=disturbance_scale, friction=friction,
            mismatch=mismatch, payload_mass=payload_mass, torque_limit=torque_limit,
            episode_length_s=episode_length_s, w_pos=w_pos, w_vel=w_vel, w_rate=w_rate,
            max_velocity=max_velocity, max_position=max_position, plant=plant)
        self._setup(config, render_mode)

    def _setup(self, config: EnvConfig, render_mode: str | None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of "
                             f"{self.metadata['render_modes']}, got {render_mode!r}")
        self.config = config
        self.render_mode = render_mode
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float64)
        self.observation_space = gym.spaces.Box(*config.observation_bounds(), dtype=np.float64)
        self._attach(render_mode)

    def __getattr__(self, name: str) -> Any:
        config = self.__dict__.get("config")
        if config is not None and name in _CONFIG_ATTRS:
            return getattr(config, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def _attach(self, render_mode: str | None) -> None:
        """Build the simulator: this env is the batch of one of the shared core."""
        self._batch = ArmBatch([self.config], self.dt, gui=render_mode == "human")
        self._action = np.empty((1, 3))  # the core's action buffer
        # Views of the core's row for ``_info``: the (3,) fields as rows of one (k, 3) block
        # (one copy, unpacked into row views), the scalar columns read with one tolist().
        self._info_block = self._batch.info[0, :3 * len(INFO_ARRAYS)].reshape(len(INFO_ARRAYS), 3)
        self._info_rest = self._batch.info[0, 3 * len(INFO_ARRAYS):]

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode. ``options`` may hold ``initial_position`` ((3,) rad, this
        episode only, within ``max_position``); any other key is refused, not ignored."""
        self._check_open("reset")
        seed = check_optional_seed("seed", seed)
        q0 = self.initial_position.copy()
        if options is not None:
            check_keys("reset options", options, RESET_OPTIONS)
            if "initial_position" in options:
                q0 = self.config.check_start(check_vector3("reset options initial_position",
                                                           options["initial_position"]),
                                             "reset options initial_position")
        super().reset(seed=seed)
        obs = self._batch.reset_arm(0, self.np_random, q0)
        return obs.copy(), {"time": 0.0}

    def step(self, action: ArrayLike):
        batch = self._batch
        if batch.sim.client < 0:
            self._check_open("step")
        self._action[0] = self._check_action(action)
        if batch.step(self._action) >= 0:
            raise ValueError(f"action must be finite (no NaN or inf), got {self._action[0]}")
        reason = batch.reason(0) if batch.code.item(0) else ""
        info = self._info(reason)
        if self.render_mode == "human":
            self.render()
        obs = batch.obs[0].copy()  # the caller may modify it without touching the env's state
        if reason:
            # A run-away arm overshoots the bound it is stopped at (q̇ = 50.36 > 50 rad/s):
            # the last observation is clipped into observation_space (info keeps the truth).
            obs = np.clip(obs, self.observation_space.low, self.observation_space.high)
        return obs, self._last_reward, bool(reason), batch.truncated.item(0), info

    def _info(self, reason: str) -> dict[str, Any]:
        """This step's info: arrays (3,) (rows of one fresh copy of the core's (3,) fields),
        and scalars; also sets ``_last_reward`` (this step's reward, a float)."""
        info = dict(zip(_INFO_ARRAY_NAMES, self._info_block.copy()))
        info["action_clipped"] = self._batch.clipped[0].copy()
        rest = self._info_rest.tolist()
        for name, col in _INFO_SCALAR_COLUMNS:
            info[name] = rest[col]
        info["termination_reason"] = reason
        self._last_reward = rest[_REWARD_COLUMN]
        return info

    render_width, render_height = 480, 360  # px of an "rgb_array" frame

    def render(self):
        self._check_open("render")
        if self.render_mode == "rgb_array":
            return self._sim.render(self.render_width, self.render_height)
        return None

    # ------------------------------------------------------------------ copies
    def __getstate__(self) -> dict[str, Any]:
        """Constructor arguments and the episode's state; ``copy.deepcopy`` and ``pickle``
        rebuild the env from them with its own PyBullet client (never a shared one)."""
        if self.render_mode == "human":
            raise TypeError("a FaraAT2Env with render_mode='human' cannot be copied or pickled "
                            "(PyBullet allows one GUI per process); make a new env instead")
        return {"config": self.config, "render_mode": self.render_mode, "spec": self.spec,
                "np_random": self._np_random, "np_random_seed": self._np_random_seed,
                "arm": self._batch.arm_state(0),
                "render_size": (self.render_width, self.render_height)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        import copy

        self._setup(state["config"], state["render_mode"])
        self.spec = state["spec"]
        self._np_random = copy.deepcopy(state["np_random"])
        self._np_random_seed = state["np_random_seed"]
        self._batch.restore_arm(0, copy.deepcopy(state["arm"]))
        self.render_width, self.render_height = state["render_size"]

    def close(self) -> None:
        self._batch.close()

    @property
    def _sim(self):
        """The PyBullet world of this env's one arm (``fara_gym.sim.BulletWorld``)."""
        return self._batch.sim

    # ------------------------------------------------------------------ helpers
    def _check_open(self, what: str) -> None:
        if self._sim.client < 0:
            raise RuntimeError(f"FaraAT2Env.{what}() after close(): the simulator is "
                               f"disconnected; make a new env")

    @property
    def time(self) -> float:
        """Simulated time of the current state [s]."""
        return int(self._batch.k[0]) * self.dt

    @property
    def tracking_error(self) -> NDArray:
        """q − q_d (3,) [rad] of the current observation."""
        obs = self._batch.obs[0]
        return obs[OBS.q] - obs[OBS.q_ref]

    @property
    def reference(self):
        """The reference of the current episode (``fara_gym.references.SinusoidReference``)."""
        return self._batch.references[0]

    def _check_action(self, action: ArrayLike) -> NDArray:
        if type(action) is np.ndarray and action.dtype == np.float64 and action.shape == (3,):
            return action  # the common case; finiteness is checked by the core's step
        a = check_real_array("action", action, (3,))  # complex, str, bool, object refused
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite (no NaN or inf), got {a}")
        return a
