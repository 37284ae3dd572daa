"""One arm's options and plant as a frozen, validated record: what the env core reads.

``EnvConfig(**options)`` checks every option of ``FaraAT2-v0`` (names, defaults and
messages are ``FaraAT2Env``'s keyword arguments) and resolves the plant: the true and the
nominal model, the default start. ``FaraAT2Env`` is built from one, ``FaraAT2VectorEnv``
holds one per arm, ``fara_gym.batch.ArmBatch`` steps a sequence of them, and
``dataclasses.replace(config, **changes)`` gives a new validated one.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fara_gym.model import RobotModel
from fara_gym.plants import DEFAULT_PLANT, get_plant
from fara_gym.references import DERIVATIVE_MODES
from fara_gym.spaces import OBS, OBS_DIM
from fara_gym.validation import (ValidationError, check_bool, check_choice, check_number,
                                 check_vector3)

DT = 0.001  # s, the paper's fixed step
REFERENCES = ("paper", "random")
MAX_TIME_S = 1e5  # s: the observation bound on time (1e8 steps), far beyond any episode
MAX_REFERENCE_ACCELERATION = 100.0  # rad/s²: the references here stay below ~3
# Physical bounds of the options (fara_gym.validation checks them; see docs/reliability.md).
MAX_TORQUE_LIMIT = 1e5  # N·m: 100× the default; beyond it a unit action means nothing physical
MAX_DISTURBANCE_SCALE = 100.0  # × the paper's τ_d (the hardest scenario uses 2)
MAX_WEIGHT = 1e6  # reward weights: larger ones only rescale the reward to overflow
MAX_VELOCITY_BOUND = 1e4  # rad/s
MAX_POSITION_BOUND = 1e3  # rad


def _scalar(name: str, value: float, low: float, high: float | None = None,
            strict_low: bool = False) -> float:
    return check_number(name, value, low, high, low_open=strict_low)


@dataclass(frozen=True, eq=False)
class EnvConfig:
    """The options of one arm (``FaraAT2Env``'s arguments but ``render_mode``), validated
    in this order when built; ``initial_position`` None is the plant's p(0), and ``plant``
    a name of ``fara_gym.plants.PLANTS`` or a ``PlantReading``."""

    reference: str = "paper"
    reference_derivatives: str = "discrete"
    initial_position: Any = None
    initial_position_noise: float = 0.0
    disturbance: bool = True
    disturbance_scale: float = 1.0
    friction: bool = True
    mismatch: float = 0.15
    payload_mass: float = 0.0
    torque_limit: Any = 1000.0
    episode_length_s: float | None = None
    w_pos: float = 100.0
    w_vel: float = 1.0
    w_rate: float = 10.0
    max_velocity: float = 50.0
    max_position: float = 2.0 * np.pi
    plant: Any = field(default=DEFAULT_PLANT)

    def __post_init__(self) -> None:
        plant = get_plant(self.plant)
        start = plant.initial_position() if self.initial_position is None else self.initial_position
        values = {
            "plant": plant,
            "reference": check_choice("reference", self.reference, REFERENCES),
            "reference_derivatives": check_choice("reference_derivatives",
                                                  self.reference_derivatives, DERIVATIVE_MODES),
            "initial_position": check_vector3("initial_position", start),
            "initial_position_noise": _scalar("initial_position_noise",
                                              self.initial_position_noise, 0.0, np.pi),
            "disturbance": check_bool("disturbance", self.disturbance),
            "disturbance_scale": _scalar("disturbance_scale", self.disturbance_scale, 0.0,
                                         MAX_DISTURBANCE_SCALE),
            "friction": check_bool("friction", self.friction),
            # 1 − mismatch scales the controller's model: it must stay > 0, so 1 is excluded.
            "mismatch": check_number("mismatch", self.mismatch, 0.0, 1.0, high_open=True),
            "payload_mass": _scalar("payload_mass", self.payload_mass, 0.0, 1000.0),
            "torque_limit": check_vector3("torque_limit", self.torque_limit, 0.0,
                                          MAX_TORQUE_LIMIT, low_open=True),
            "episode_length_s": None if self.episode_length_s is None else _scalar(
                "episode_length_s", self.episode_length_s, 0.0, MAX_TIME_S, strict_low=True),
            "w_pos": _scalar("w_pos", self.w_pos, 0.0, MAX_WEIGHT),
            "w_vel": _scalar("w_vel", self.w_vel, 0.0, MAX_WEIGHT),
            "w_rate": _scalar("w_rate", self.w_rate, 0.0, MAX_WEIGHT),
            "max_velocity": _scalar("max_velocity", self.max_velocity, 0.0, MAX_VELOCITY_BOUND,
                                    strict_low=True),
            "max_position": _scalar("max_position", self.max_position, 0.0, MAX_POSITION_BOUND,
                                    strict_low=True),
        }
        for name, value in values.items():
            object.__setattr__(self, name, value)
        self.check_start(self.initial_position, "initial_position")

    # ------------------------------------------------------------------ derived
    dt = DT

    @property
    def reference_kind(self) -> str:
        return self.reference

    @cached_property
    def model(self) -> RobotModel:
        """The true model: the plant's arm, with the payload if any."""
        arm = self.plant.arm()
        return RobotModel(arm.with_payload(self.payload_mass) if self.payload_mass > 0 else arm)

    @cached_property
    def nominal_model(self) -> RobotModel:
        """The controller's model: (1 − mismatch) × the arm without the payload."""
        if self.payload_mass > 0:
            return RobotModel(self.plant.arm(), scale=1.0 - self.mismatch)
        return self.model.scaled(1.0 - self.mismatch)

    def options(self) -> dict[str, Any]:
        """The keyword arguments this config was built from, resolved (an env rebuilt from
        them has this config's values)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def check_start(self, q0: NDArray, name: str) -> NDArray:
        """A start state inside the divergence bound: |q0| + noise ≤ max_position."""
        reach = float(np.abs(q0).max()) + self.initial_position_noise
        if reach > self.max_position:
            raise ValidationError(
                f"{name} {q0.tolist()} (+ initial_position_noise {self.initial_position_noise:g}) "
                f"must lie within max_position = {self.max_position:g} rad, reaching {reach:g} rad")
        return q0

    def observation_bounds(self) -> tuple[NDArray, NDArray]:
        """(low, high) (19,) of the observation space. Finite where the env enforces a bound
        (q and q̇ end the episode beyond them; the references stay within a few rad;
        torques are clipped); time up to MAX_TIME_S."""
        high = np.empty(OBS_DIM)
        high[OBS.q] = high[OBS.q_ref] = self.max_position
        high[OBS.qd] = high[OBS.qd_ref] = self.max_velocity
        high[OBS.qdd_ref] = MAX_REFERENCE_ACCELERATION
        high[OBS.torque] = self.torque_limit
        high[OBS.time] = MAX_TIME_S
        low = -high
        low[OBS.time] = 0.0
        return low, high


OPTION_NAMES = tuple(f.name for f in fields(EnvConfig))


__all__ = ["EnvConfig", "OPTION_NAMES"]
