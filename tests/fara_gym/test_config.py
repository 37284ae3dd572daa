"""The env's config: validated once, frozen, and what the env, the vector env and the core read."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fara_gym.config import OPTION_NAMES, EnvConfig
from fara_gym.env import FaraAT2Env
from fara_gym.vector_env import FaraAT2VectorEnv


def test_config_is_the_env_options_validated_with_the_env_messages():
    import inspect

    assert set(OPTION_NAMES) == set(inspect.signature(FaraAT2Env.__init__).parameters) - {
        "self", "render_mode"}
    for bad in ({"mismatch": 1.0}, {"torque_limit": [1, 2]}, {"reference": "spline"}):
        with pytest.raises(ValueError) as from_env:
            FaraAT2Env(**bad)
        with pytest.raises(ValueError) as from_config:
            EnvConfig(**bad)
        assert str(from_env.value) == str(from_config.value)


def test_config_is_frozen_and_replace_validates_again():
    config = EnvConfig(payload_mass=2.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.mismatch = 0.3
    assert np.array_equal(config.torque_limit, [1000.0] * 3)  # resolved to (3,)
    assert config.nominal_model.scale == 0.85 and config.model.params.mass[-1] > 0
    with pytest.raises(ValueError, match="max_position"):
        dataclasses.replace(config, max_position=0.1)  # the start no longer fits
    env = FaraAT2Env(**config.options())
    assert env.config.options().keys() == config.options().keys()
    assert env.payload_mass == 2.0 and env.nominal_model.scale == 0.85
    env.close()


def test_arm_options_and_episode_options_take_a_config():
    config = EnvConfig(payload_mass=3.0, disturbance_scale=2.0)
    by_config = FaraAT2VectorEnv(num_envs=2, arm_options=[{}, config])
    by_options = FaraAT2VectorEnv(num_envs=2, arm_options=[{}, {"payload_mass": 3.0,
                                                                "disturbance_scale": 2.0}])
    assert by_config.arms[1] is config
    drawn = FaraAT2VectorEnv(num_envs=2, episode_options=lambda i, rng: (config, None))
    runs = []
    for venv in (by_config, by_options, drawn):
        obs, _ = venv.reset(seed=4)
        for _ in range(20):
            obs, *_ = venv.step(np.full((2, 3), 0.05))
        runs.append(obs[1])
        venv.close()
    assert runs[0].tobytes() == runs[1].tobytes() == runs[2].tobytes()
    assert drawn.arms[0] is config
