"""The FARA-AT2 joint-space tracking task as a Gymnasium environment."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from fara_gym.batch import INFO_ARRAYS, INFO_SCALARS, ArmBatch
from fara_gym.kernels import INFO
from fara_gym.model import ArmParameters, RobotModel
from fara_gym.plants import DEFAULT_PLANT, PlantReading, get_plant
from fara_gym.references import DERIVATIVE_MODES
from fara_gym.spaces import OBS, OBS_DIM
from fara_gym.validation import (ValidationError, check_bool, check_choice, check_keys,
                                 check_number, check_optional_seed, check_real_array,
                                 check_vector3)

# ``_info``'s layout: the (3,) fields of the core's info row come first, in INFO_ARRAYS'
# order (checked here, so a reordered INFO cannot silently mislabel a field).
_INFO_ARRAY_NAMES = tuple(name for name, _ in INFO_ARRAYS)
assert all(sl == slice(3 * i, 3 * i + 3) for i, (_, sl) in enumerate(INFO_ARRAYS))
_INFO_SCALAR_COLUMNS = tuple((name, col - 3 * len(INFO_ARRAYS)) for name, col in INFO_SCALARS)
_REWARD_COLUMN = INFO.reward - 3 * len(INFO_ARRAYS)

REFERENCES = ("paper", "random")
MAX_TIME_S = 1e5  # s: the observation bound on time (1e8 steps), far beyond any episode
MAX_REFERENCE_ACCELERATION = 100.0  # rad/s²: the references here stay below ~3


def _vector3(name: str, value: ArrayLike, low: float = -np.inf, high: float = np.inf,
             strict_low: bool = False) -> NDArray:
    return check_vector3(name, value, None if low == -np.inf else low,
                         None if high == np.inf else high, low_open=strict_low)


def _scalar(name: str, value: float, low: float, high: float = np.inf,
            strict_low: bool = False) -> float:
    return check_number(name, value, low, None if high == np.inf else high, low_open=strict_low)


def _choice(name: str, value: str, choices: tuple[str, ...]) -> str:
    return check_choice(name, value, choices)


# Physical bounds of the options (fara_gym.validation checks them; see docs/reliability.md).
MAX_TORQUE_LIMIT = 1e5  # N·m: 100× the default; beyond it a unit action means nothing physical
MAX_DISTURBANCE_SCALE = 100.0  # × the paper's τ_d (the hardest scenario uses 2)
MAX_WEIGHT = 1e6  # reward weights: larger ones only rescale the reward to overflow
MAX_VELOCITY_BOUND = 1e4  # rad/s
MAX_POSITION_BOUND = 1e3  # rad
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

    ## Arguments
    plant: which reading of the paper's lost minus signs the robot and task follow, a
        name of ``fara_gym.plants.PLANTS`` (default ``DEFAULT_PLANT``; ``"as_printed"``
        takes every printed number as positive) or a ``PlantReading``. It fixes the CoMs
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
    dt = 0.001  # s, the paper's fixed step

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
        # What a copy or an unpickled env is rebuilt from (``__getstate__``).
        self._init_kwargs = {k: v for k, v in locals().items() if k not in ("self", "__class__")}
        self.plant = get_plant(plant)
        if initial_position is None:
            initial_position = self.plant.initial_position()
        self.reference_kind = _choice("reference", reference, REFERENCES)
        self.reference_derivatives = _choice("reference_derivatives", reference_derivatives,
                                             DERIVATIVE_MODES)
        self.initial_position = _vector3("initial_position", initial_position)
        self.initial_position_noise = _scalar("initial_position_noise", initial_position_noise, 0.0, np.pi)
        self.disturbance = check_bool("disturbance", disturbance)
        self.disturbance_scale = _scalar("disturbance_scale", disturbance_scale, 0.0,
                                         MAX_DISTURBANCE_SCALE)
        self.friction = check_bool("friction", friction)
        # 1 − mismatch scales the controller's model: it must stay > 0, so 1 is excluded.
        self.mismatch = check_number("mismatch", mismatch, 0.0, 1.0, high_open=True)
        self.payload_mass = _scalar("payload_mass", payload_mass, 0.0, 1000.0)
        self.torque_limit = _vector3("torque_limit", torque_limit, 0.0, MAX_TORQUE_LIMIT,
                                     strict_low=True)
        self.episode_length_s = None if episode_length_s is None else _scalar(
            "episode_length_s", episode_length_s, 0.0, MAX_TIME_S, strict_low=True)
        self.w_pos = _scalar("w_pos", w_pos, 0.0, MAX_WEIGHT)
        self.w_vel = _scalar("w_vel", w_vel, 0.0, MAX_WEIGHT)
        self.w_rate = _scalar("w_rate", w_rate, 0.0, MAX_WEIGHT)
        self.max_velocity = _scalar("max_velocity", max_velocity, 0.0, MAX_VELOCITY_BOUND,
                                    strict_low=True)
        self.max_position = _scalar("max_position", max_position, 0.0, MAX_POSITION_BOUND,
                                    strict_low=True)
        self.check_start(self.initial_position, "initial_position")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of "
                             f"{self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode

        arm = self.plant.arm()
        self.model = RobotModel(arm.with_payload(self.payload_mass) if self.payload_mass > 0 else arm)
        self.nominal_model = (RobotModel(arm, scale=1.0 - self.mismatch) if self.payload_mass > 0
                              else self.model.scaled(1.0 - self.mismatch))

        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float64)
        self.observation_space = gym.spaces.Box(*self._observation_bounds(), dtype=np.float64)
        self._attach(render_mode)

    def _attach(self, render_mode: str | None) -> None:
        """Build the simulator: this env is the batch of one of the shared core."""
        self._batch = ArmBatch([self], self.dt, gui=render_mode == "human")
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
                q0 = self.check_start(_vector3("reset options initial_position",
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
        return {"init_kwargs": self._init_kwargs, "spec": self.spec,
                "np_random": self._np_random, "np_random_seed": self._np_random_seed,
                "arm": self._batch.arm_state(0),
                "render_size": (self.render_width, self.render_height)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        import copy

        self.__init__(**state["init_kwargs"])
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

    def check_start(self, q0: NDArray, name: str) -> NDArray:
        """A start state inside the divergence bound: |q0| + noise ≤ max_position."""
        reach = float(np.abs(q0).max()) + self.initial_position_noise
        if reach > self.max_position:
            raise ValidationError(
                f"{name} {q0.tolist()} (+ initial_position_noise {self.initial_position_noise:g}) "
                f"must lie within max_position = {self.max_position:g} rad, reaching {reach:g} rad")
        return q0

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

    def _observation_bounds(self) -> tuple[NDArray, NDArray]:
        # Finite where the env enforces a bound (q and q̇ end the episode beyond them; the
        # references stay within a few rad; torques are clipped); time up to MAX_TIME_S.
        high = np.empty(OBS_DIM)
        high[OBS.q] = high[OBS.q_ref] = self.max_position
        high[OBS.qd] = high[OBS.qd_ref] = self.max_velocity
        high[OBS.qdd_ref] = MAX_REFERENCE_ACCELERATION
        high[OBS.torque] = self.torque_limit
        high[OBS.time] = MAX_TIME_S
        low = -high
        low[OBS.time] = 0.0
        return low, high

    def _check_action(self, action: ArrayLike) -> NDArray:
        if type(action) is np.ndarray and action.dtype == np.float64 and action.shape == (3,):
            return action  # the common case; finiteness is checked by the core's step
        a = check_real_array("action", action, (3,))  # complex, str, bool, object refused
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite (no NaN or inf), got {a}")
        return a
