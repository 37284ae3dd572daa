"""The residual composition over the vector env feeds its base controllers every arm,
including arms whose episode ended inside an agent step (carried along by design): the
controllers' check of foreign observations stays silent there."""

from __future__ import annotations

import warnings

import numpy as np

from agents.config import ResidualConfig
from agents.vector_residual import ResidualVectorEnv
from fara_gym.vector_env import FaraAT2VectorEnv

# Two nominal models (two base groups), an arm that ends inside an agent step, a divergence.
OPTIONS = [{"episode_length_s": 0.0155}, {"payload_mass": 10.0, "episode_length_s": 0.2},
           {"mismatch": 0.4, "disturbance_scale": 2.0}, {"max_velocity": 0.3}]


def test_no_warning_from_the_base_controllers_of_the_vector_residual_env():
    venv = ResidualVectorEnv(FaraAT2VectorEnv(num_envs=4, arm_options=OPTIONS, autoreset_mode="Disabled"),
                             mode="residual", config=ResidualConfig(action_repeat=10, scale=10.0))
    rng = np.random.default_rng(0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obs, _ = venv.reset(seed=3)
        for _ in range(8):
            obs, *_ = venv.step(rng.uniform(-1, 1, (4, 3)))  # ended arms reset within the step
    venv.close()
    assert [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)] == []
