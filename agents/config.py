"""The agents layer's configuration: modes, algorithms, and one dataclass per layer.

- ``ResidualConfig``: the wrappers between the agent and the arm (``agents.wrappers``),
  i.e. everything of ``env_kwargs`` that is not a ``FaraAT2-v0`` option.
- ``TrainConfig``: one block of an RL-Zoo hyperparameter file (``agents/hyperparams``),
  the Zoo's own keys plus the algorithm's constructor arguments.

YAML keys and ``--set`` keys are the dataclass fields (and, for training, the
algorithm's own arguments read from its signature); an unknown key or a badly typed
value is a ``ValueError`` naming the key, the value and what is valid.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fara_gym.validation import (check_bool, check_choice, check_int, check_keys, check_length,
                                 check_number, check_vector3, is_number)

# Each mode is one registered env id; the id is the Zoo's top-level YAML key.
MODES: dict[str, str] = {"residual": "FaraAT2Residual-v0", "pure": "FaraAT2Pure-v0"}
ENV_IDS: dict[str, str] = {v: k for k, v in MODES.items()}
ALGOS = ("sac", "td3", "ppo")
RESIDUAL_SPACES = ("torque", "acceleration", "decoupled")
NOISE_TYPES = ("normal", "ornstein-uhlenbeck")


def algo_class(algo: str) -> type:
    """The Stable-Baselines3 class of ``algo`` (imports torch)."""
    check_choice("algo", algo, ALGOS)
    import stable_baselines3

    return getattr(stable_baselines3, algo.upper())


@dataclass(frozen=True)
class ResidualConfig:
    """The agent's wrappers (``agents.wrappers.wrap_agent_env``); see that module.

    base: the base controller's name in ``controllers.METHODS`` (residual mode), e.g. "A4".
    action_repeat: physics steps per agent step (≥ 1); 10 = a 100 Hz agent.
    scale: residual (pure mode: total) torque per unit action [N·m], scalar or 3 values.
    gate_error: None or [rad] > 0, the residual of joint i times min(1, |e1_i|/gate_error).
    action_penalty: −w Σa² per physics step (≥ 0). log_error_weight: −w Σ log10(1+|e|/1e-7).
    hide_residual: the base controller is told its own torque was applied.
    residual_space: "torque", "acceleration" (Ŵ·r) or "decoupled" (Ŵ·diag(Ŵ⁻¹)·r).
    gate_floor: [rad] ≥ 0, scalar or 3 values (one per joint), a dead band below the gate
        (needs gate_error, the ramp's width): g_i = clip((|e1_i| − gate_floor_i)/gate_error, 0, 1). active_after_s: [s] ≥ 0, the
        residual is exactly 0 before. residual_filter_s: [s] ≥ 0, first-order lag on the
        residual (0: none). features: "full" or "no_time" (no clock in the observation).
    termination_penalty: ≥ 0, subtracted once when the env terminates on divergence.
    restoring_only: the residual of joint i is kept only where it pushes joint i toward its
        reference (r_i·e1_i ≤ 0), 0 otherwise.
    """

    base: str = "A4"
    action_repeat: int = 10
    scale: float | tuple[float, float, float] = 20.0
    gate_error: float | None = None
    action_penalty: float = 0.0
    log_error_weight: float = 0.0
    hide_residual: bool = False
    residual_space: str = "torque"
    gate_floor: float | tuple[float, float, float] = 0.0
    active_after_s: float = 0.0
    residual_filter_s: float = 0.0
    features: str = "full"
    termination_penalty: float = 0.0
    restoring_only: bool = False

    def __post_init__(self) -> None:
        from controllers import METHODS

        check_choice("base", self.base, METHODS)
        object.__setattr__(self, "action_repeat", check_int("action_repeat", self.action_repeat, 1))
        # A scalar stays a scalar (config.json records what was given); 3 values → a tuple.
        if is_number(self.scale):
            object.__setattr__(self, "scale", check_number("scale", self.scale, 0.0, low_open=True))
        else:
            object.__setattr__(self, "scale", tuple(float(x) for x in check_vector3(
                "scale", self.scale, 0.0, low_open=True)))
        if self.gate_error is not None:
            object.__setattr__(self, "gate_error", check_number("gate_error", self.gate_error, 0.0,
                                                                low_open=True))
        object.__setattr__(self, "action_penalty", check_number("action_penalty", self.action_penalty, 0.0))
        object.__setattr__(self, "log_error_weight", check_number("log_error_weight", self.log_error_weight, 0.0))
        object.__setattr__(self, "hide_residual", check_bool("hide_residual", self.hide_residual))
        object.__setattr__(self, "restoring_only", check_bool("restoring_only", self.restoring_only))
        check_choice("residual_space", self.residual_space, RESIDUAL_SPACES)
        if isinstance(self.gate_floor, (list, tuple, np.ndarray)):
            # One dead band per joint [rad]: A4 holds the joints at different precisions.
            floors = check_length("gate_floor", self.gate_floor, 3, "numbers [rad] (or one number)")
            object.__setattr__(self, "gate_floor", tuple(check_number(f"gate_floor[{i}]", g, 0.0)
                                                         for i, g in enumerate(floors)))
        else:
            object.__setattr__(self, "gate_floor", check_number("gate_floor", self.gate_floor, 0.0))
        for name in ("active_after_s", "residual_filter_s", "termination_penalty"):
            object.__setattr__(self, name, check_number(name, getattr(self, name), 0.0))
        if np.any(np.asarray(self.gate_floor) > 0) and self.gate_error is None:
            raise ValueError("gate_floor > 0 needs gate_error (the width of the gate's ramp)")
        check_choice("features", self.features, FEATURES)

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ResidualConfig:
        return cls(**check_keys("residual wrapper options", data, cls.keys()))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/YAML values (lists, floats), as written to ``config.json``."""
        d = dataclasses.asdict(self)
        for key in ("scale", "gate_floor"):
            if isinstance(d[key], tuple):
                d[key] = list(d[key])
        return d

    @property
    def scale_vector(self) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.scale, dtype=np.float64), (3,)).copy()


# Options that only mean something on top of a base controller: given in pure mode they
# would be silently ignored, so they are refused there.
RESIDUAL_ONLY = ("base", "gate_error", "hide_residual", "residual_space", "gate_floor", "active_after_s",
                 "residual_filter_s", "restoring_only")
FEATURES = ("full", "no_time")  # the agent's observation: 20 values, or 18 without the clock


def split_env_kwargs(env_kwargs: dict[str, Any], mode: str) -> tuple[str | None, ResidualConfig, dict[str, Any]]:
    """``env_kwargs`` of an agent env id → (scenario, wrapper config, ``FaraAT2-v0`` options).

    Every key is a ``ResidualConfig`` field, ``scenario`` or an argument of ``FaraAT2Env``;
    anything else is a ``ValueError`` listing both sets.
    """
    from fara_gym.env import FaraAT2Env

    check_choice("mode", mode, MODES)
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"env_kwargs must be a mapping, got {env_kwargs!r}")
    env_keys = set(inspect.signature(FaraAT2Env.__init__).parameters) - {"self"}
    wrapper_keys = set(ResidualConfig.keys())
    unknown = sorted(set(env_kwargs) - env_keys - wrapper_keys - {"scenario"})
    if unknown:
        raise ValueError(f"unknown env_kwargs key(s) {unknown} for {MODES[mode]}; valid: 'scenario', "
                         f"wrapper options {sorted(wrapper_keys)}, env options {sorted(env_keys)}")
    if mode == "pure":
        bad = sorted(set(env_kwargs) & set(RESIDUAL_ONLY))
        if bad:
            raise ValueError(f"{bad} only apply to mode 'residual' ({MODES['residual']}), not to {MODES['pure']}")
    wrapper = ResidualConfig.from_dict({k: v for k, v in env_kwargs.items() if k in wrapper_keys})
    env_options = {k: v for k, v in env_kwargs.items() if k in env_keys}
    return env_kwargs.get("scenario"), wrapper, env_options


_SCHEDULE = re.compile(r"^lin_[0-9.eE+-]+$")  # the Zoo's linear schedules, "lin_0.001"


# Types and ranges of the SB3 hyperparameters this project's YAML files use, applied by
# ``TrainConfig`` to its ``algo_kwargs`` (and ``n_envs``) however the config is built; a
# key not listed is type-checked against the algorithm's default.
def _number(lo: float | None, hi: float | None, lo_open: bool = False):
    return lambda name, v: check_number(name, v, lo, hi, low_open=lo_open)


def _integer(lo: int | None, hi: int | None = None):
    return lambda name, v: check_int(name, v, lo, hi)


MAX_N_ENVS = 256  # training envs: arms of one PyBullet world

HYPERPARAM_CHECKS = {
    "learning_rate": _number(0.0, 1.0, lo_open=True),
    "gamma": _number(0.0, 1.0),
    "tau": _number(0.0, 1.0, lo_open=True),
    "gae_lambda": _number(0.0, 1.0),
    "clip_range": _number(0.0, 1.0, lo_open=True),
    "vf_coef": _number(0.0, None),
    "max_grad_norm": _number(0.0, None, lo_open=True),
    "action_noise_std": _number(0.0, 10.0),
    "policy_delay": _integer(1),
    "target_policy_noise": _number(0.0, 10.0),
    "target_noise_clip": _number(0.0, 10.0),
    "batch_size": _integer(1),
    "buffer_size": _integer(1),
    "learning_starts": _integer(0),
    "gradient_steps": _integer(-1),
    "n_steps": _integer(1),
    "n_epochs": _integer(1),
    "n_envs": _integer(1, MAX_N_ENVS),
    "normalize_obs": check_bool,
    "train_freq": _integer(1),
}
_SCHEDULED = ("learning_rate", "clip_range", "clip_range_vf")


def check_hyperparam(key: str, value: Any) -> bool:
    """Range-check ``value`` if ``key`` is in the table (``ValueError`` naming the key);
    ``True`` if it was checked. Schedules (``lin_3e-4``) and ``train_freq``'s
    (frequency, unit) pair are SB3's own forms and pass; ``ent_coef`` may be ``auto…``."""
    if key in _SCHEDULED and isinstance(value, str) and _SCHEDULE.match(value):
        return True
    if key == "train_freq" and isinstance(value, (list, tuple)):
        return True
    if key == "ent_coef":
        if not (isinstance(value, str) and value.startswith("auto")):
            check_number(f"hyperparameter {key}", value, 0.0)
        return True
    if key in HYPERPARAM_CHECKS:
        HYPERPARAM_CHECKS[key](f"hyperparameter {key}", value)
        return True
    return False


def check_hyperparams(hp: dict) -> dict:
    """Values of the known keys of a hyperparameter block (``ValueError`` naming the key)."""
    for key, value in hp.items():
        check_hyperparam(key, value)
    return hp


@dataclass(frozen=True)
class TrainConfig:
    """One block of an RL-Zoo hyperparameter file, resolved and validated once.

    The Zoo's keys are fields; every other key is an argument of the algorithm's
    constructor (``algo_kwargs``), checked against its signature and its default's type.
    Built once at the entry (``agents.train.load_hyperparams``) and handed down: its
    ``env_kwargs`` resolved into ``scenario``, ``residual`` (the wrappers'
    ``ResidualConfig``) and ``env_options`` (``FaraAT2-v0`` options), which the layers
    below take as they are.
    """

    algo: str
    mode: str
    n_timesteps: int
    policy: str = "MlpPolicy"
    n_envs: int = 1
    normalize: bool | dict = False
    env_kwargs: dict = field(default_factory=dict)
    env_wrapper: Any = None
    noise_type: str | None = None
    noise_std: float = 0.1
    algo_kwargs: dict = field(default_factory=dict)
    scenario: str | None = field(init=False, compare=False)
    residual: ResidualConfig = field(init=False, compare=False)
    env_options: dict = field(init=False, compare=False)

    ZOO_KEYS = ("n_timesteps", "policy", "n_envs", "normalize", "env_kwargs", "env_wrapper",
                "noise_type", "noise_std")
    # The algorithm's arguments that the Zoo sets itself (not from the file).
    RESERVED = ("env", "seed", "verbose", "tensorboard_log", "device", "_init_setup_model")

    def __post_init__(self) -> None:
        check_choice("algo", self.algo, ALGOS)
        check_choice("mode", self.mode, MODES)
        check_int("n_timesteps", self.n_timesteps, 1)
        if not isinstance(self.policy, str):
            raise ValueError(f"policy must be a name (MlpPolicy or a dotted class path), got {self.policy!r}")
        check_int("n_envs", self.n_envs, 1)
        check_hyperparam("n_envs", self.n_envs)
        if not isinstance(self.normalize, (bool, dict)):
            raise ValueError(f"normalize must be true/false or a mapping of VecNormalize arguments, "
                             f"got {self.normalize!r}")
        if isinstance(self.normalize, dict):
            from stable_baselines3.common.vec_env import VecNormalize

            valid = set(inspect.signature(VecNormalize.__init__).parameters) - {"self", "venv"}
            check_keys("normalize", self.normalize, valid)
        if self.noise_type is not None:
            check_choice("noise_type", self.noise_type, NOISE_TYPES)
        check_number("noise_std", self.noise_std, 0.0)
        for name, value in zip(("scenario", "residual", "env_options"), split_env_kwargs(self.env_kwargs, self.mode)):
            object.__setattr__(self, name, value)
        self._check_algo_kwargs()

    def split_env_kwargs(self) -> tuple[str | None, ResidualConfig, dict[str, Any]]:
        """``env_kwargs`` as (scenario, wrapper config, ``FaraAT2-v0`` options), as
        resolved at construction (``split_env_kwargs`` of this block's mode)."""
        return self.scenario, self.residual, self.env_options

    def _check_algo_kwargs(self) -> None:
        for key, value in self.algo_kwargs.items():  # ranges first: no SB3 needed for them
            if key not in self.RESERVED:
                check_hyperparam(key, value)
        params = inspect.signature(algo_class(self.algo).__init__).parameters
        valid = set(params) - {"self", "policy", *self.RESERVED}
        for key, value in self.algo_kwargs.items():
            if key not in valid:
                raise ValueError(f"unknown hyperparameter {key!r} for {self.algo}; valid: "
                                 f"{sorted(set(self.ZOO_KEYS) | valid)}")
            default = params[key].default
            if key in ("learning_rate", "clip_range", "clip_range_vf") and isinstance(value, str) \
                    and _SCHEDULE.match(value):
                continue
            if key == "train_freq" and isinstance(value, (list, tuple)):
                continue  # (frequency, "step" | "episode"), as SB3 takes it
            if isinstance(default, bool):
                check_bool(key, value)
            elif is_number(default):
                check_number(key, value)
                if isinstance(default, int) and not float(value).is_integer():
                    raise ValueError(f"{key} must be an integer, got {value!r}")
            elif key == "policy_kwargs" and not isinstance(value, (dict, str)):
                raise ValueError(f"policy_kwargs must be a mapping, got {value!r}")

    @classmethod
    def from_block(cls, algo: str, mode: str, block: dict[str, Any]) -> TrainConfig:
        if not isinstance(block, dict):
            raise ValueError(f"the {MODES[mode]} block must be a mapping, got {block!r}")
        zoo = {k: v for k, v in block.items() if k in cls.ZOO_KEYS}
        if "n_timesteps" not in zoo:
            raise ValueError(f"the {MODES[mode]} block has no n_timesteps (the Zoo requires it)")
        if isinstance(zoo.get("n_timesteps"), float) and zoo["n_timesteps"].is_integer():
            zoo["n_timesteps"] = int(zoo["n_timesteps"])  # the Zoo writes !!float 1e5
        rest = {k: v for k, v in block.items() if k not in cls.ZOO_KEYS}
        return cls(algo=algo, mode=mode, **zoo, algo_kwargs=rest)

    def to_block(self) -> dict[str, Any]:
        """The Zoo block again (what ``config.json`` records as ``hyperparams``)."""
        block = {k: getattr(self, k) for k in self.ZOO_KEYS}
        if self.noise_type is None:
            block.pop("noise_type"), block.pop("noise_std")
        if self.env_wrapper is None:
            block.pop("env_wrapper")
        return {**block, **self.algo_kwargs}


def parse_value(key: str, text: str) -> Any:
    """A ``--set`` value: YAML scalars and flow collections (``[16, 16]``, ``null``, ``true``)."""
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"--set {key}: cannot parse {text!r}: {exc}") from None


def apply_overrides(block: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """``key=value`` items applied to a Zoo block (dotted keys for nested mappings:
    ``env_kwargs.scale=20``, ``policy_kwargs.net_arch=[16, 16]``). Validation of keys
    and values is the dataclasses' (``TrainConfig``), after all overrides."""
    import copy

    block = copy.deepcopy(block)
    for item in overrides or []:
        if not isinstance(item, str) or "=" not in item:
            raise ValueError(f"--set takes key=value, got {item!r}")
        key, text = item.split("=", 1)
        key = key.strip()
        *parents, leaf = key.split(".")
        node = block
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"--set {key}: {p} is not a mapping")
        node[leaf] = parse_value(key, text)
    return block
