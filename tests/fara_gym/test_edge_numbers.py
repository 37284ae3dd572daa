"""Numbers and types at the edge: an integer too large for a float is refused as out of
range (naming the field), never an OverflowError; a controller's ``predict`` refuses what
is not an observation with the argument's name and the expected shape."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import controllers
from fara_gym.env import FaraAT2Env
from fara_gym.validation import check_int, check_number, check_vector3

HUGE = 10**400

ENV_NUMBERS = ["disturbance_scale", "w_rate", "w_pos", "w_vel", "torque_limit", "payload_mass",
               "episode_length_s", "initial_position_noise", "max_velocity", "max_position",
               "mismatch", "initial_position"]


@pytest.mark.parametrize("value", [HUGE, -HUGE, [HUGE, 0, 0]], ids=["+1e400", "-1e400", "in a list"])
@pytest.mark.parametrize("field", ENV_NUMBERS)
def test_a_huge_integer_env_option_is_a_value_error_naming_the_field(field, value):
    if isinstance(value, list) and field in ("episode_length_s", "initial_position_noise",
                                             "payload_mass", "mismatch", "disturbance_scale",
                                             "w_pos", "w_vel", "w_rate"):
        pytest.skip("a scalar option")
    with pytest.raises(ValueError, match=field):
        FaraAT2Env(**{field: value})


def test_the_checks_give_the_range_for_a_huge_integer():
    with pytest.raises(ValueError, match=r"x must be a finite number in \[0, 100\], got 1000"):
        check_number("x", HUGE, 0, 100)
    with pytest.raises(ValueError, match=r"v must be a number or 3 numbers in \[0, inf\)"):
        check_vector3("v", [1, HUGE, 2], 0)
    with pytest.raises(ValueError, match=r"n must be an integer in \[1, 10\]"):
        check_int("n", HUGE, 1, 10)


@pytest.mark.parametrize("name", list(controllers.METHODS))
def test_a_huge_integer_controller_parameter_is_a_value_error(name):
    env = FaraAT2Env()
    cls = controllers.METHODS[name]
    config = cls.from_env(env).config
    for f in dataclasses.fields(config):
        if f.type not in ("float", "int", float, int):
            continue
        with pytest.raises(ValueError, match=f.name):
            cls.from_env(env, config=dataclasses.replace(config, **{f.name: HUGE}))
    env.close()


BAD_OBSERVATIONS = [
    ("str", "abc", r"observation must be a real array of shape \(19,\) or \(n_envs, 19\), got str"),
    ("dict", {"q": [0, 0, 0]}, r"observation must be a real array of shape \(19,\) or \(n_envs, 19\), got dict"),
    ("None", None, r"observation must be a real array"),
    ("complex", np.zeros(19, dtype=complex), "dtype complex128"),
    ("object", np.zeros(19, dtype=object), "dtype object"),
    ("ragged", [[0.0] * 19, [0.0] * 3], r"observation must be a real array"),
    ("short list", [0.0] * 5, r"shape \(19,\) or \(n_envs, 19\), got shape \(5,\)"),
    ("short array", np.zeros(5), r"shape \(19,\) or \(n_envs, 19\), got \(5,\)"),
    ("NaN", np.full(19, np.nan), "observation contains NaN or inf"),
    ("huge int", [HUGE] + [0] * 18, r"observation must be a real array"),
]


@pytest.mark.parametrize("case, value, match", BAD_OBSERVATIONS, ids=[c[0] for c in BAD_OBSERVATIONS])
@pytest.mark.parametrize("name", list(controllers.METHODS))
def test_controller_predict_refuses_what_is_not_an_observation(name, case, value, match):
    env = FaraAT2Env()
    policy = controllers.METHODS[name].from_env(env)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        policy.predict(value)
    action, _ = policy.predict(list(obs))  # a list of the right length is an observation
    np.testing.assert_array_equal(action, controllers.METHODS[name].from_env(env).predict(obs)[0])
    env.close()
