"""FaraAT2VectorEnv keeps the single env's contract: closed is closed, actions are real
numbers, arm options are env options and any iterable of them, reset options name
themselves in their errors, and a copy is refused clearly."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

from fara_gym.env import FaraAT2Env
from fara_gym.vector_env import FaraAT2VectorEnv


@pytest.fixture
def venv():
    v = FaraAT2VectorEnv(num_envs=2)
    v.reset(seed=0)
    yield v
    v.close()


@pytest.mark.parametrize("call", ["step", "reset", "substep"])
def test_after_close_every_call_is_a_clear_runtime_error(call):
    v = FaraAT2VectorEnv(num_envs=2, autoreset_mode="Disabled")
    v.reset(seed=0)
    v.close()
    run = {"step": lambda: v.step(np.zeros((2, 3))), "reset": lambda: v.reset(seed=0),
           "substep": lambda: v.substep(np.zeros((2, 3)))}[call]
    with pytest.raises(RuntimeError, match=rf"FaraAT2VectorEnv.{call}\(\) after close\(\)"):
        run()
    v.close()  # idempotent, as the single env's


BAD_ACTIONS = [
    ("complex", lambda n: np.full((n, 3), 0.1 + 0.5j)),
    ("complex list", lambda n: [[0.1j, 0, 0]] * n),
    ("str", lambda n: [["0.1", "0", "0"]] * n),
    ("object", lambda n: np.zeros((n, 3), dtype=object)),
    ("bool", lambda n: np.zeros((n, 3), dtype=bool)),
    ("ragged", lambda n: [[0.1, 0.0], [0.0, 0.0, 0.0]]),
    ("dict", lambda n: {"a": 1}),
]


@pytest.mark.parametrize("case, make", BAD_ACTIONS, ids=[c[0] for c in BAD_ACTIONS])
def test_an_action_that_is_not_real_numbers_is_refused_by_both_envs(case, make, venv):
    single = FaraAT2Env()
    single.reset(seed=0)
    try:
        with pytest.raises(ValueError, match=r"action must be a real numeric array of shape \(3,\)"):
            single.step(make(1)[0] if case not in ("dict",) else make(1))
        with pytest.raises(ValueError, match=r"actions must be a real numeric array of shape \(2, 3\)"):
            venv.step(make(2))
    finally:
        single.close()
    # Nothing changed: the next good step is the one a fresh twin takes.
    twin = FaraAT2VectorEnv(num_envs=2)
    twin.reset(seed=0)
    np.testing.assert_array_equal(venv.step(np.full((2, 3), 0.1))[0], twin.step(np.full((2, 3), 0.1))[0])
    twin.close()


@pytest.mark.parametrize("options, match", [
    ([{"render_mode": "human"}, {}], r"arm_options\[0\]: unknown key\(s\) \['render_mode'\]"),
    ([{}, {"payload_mas": 1.0}], r"arm_options\[1\]: unknown key\(s\) \['payload_mas'\]"),
    ([{}, {"payload_mass": "heavy"}], "payload_mass"),
    (5, "arm_options must be a sequence of 2 mappings"),
    ("ab", "arm_options must be a sequence of 2 mappings"),
    ({"payload_mass": 1.0}, "arm_options must be a sequence of 2 mappings"),
    ([{}], "arm_options must be a sequence of 2 mappings"),
    ([{}, 3], r"arm_options\[1\] must be a mapping"),
])
def test_arm_options_are_env_options_per_arm(options, match):
    with pytest.raises(ValueError, match=match):
        FaraAT2VectorEnv(num_envs=2, arm_options=options)


def test_any_iterable_of_arm_options_is_taken():
    per_arm = [{}, {"payload_mass": 2.0}]
    obs = []
    for options in (per_arm, tuple(per_arm), (o for o in per_arm), iter(per_arm)):
        v = FaraAT2VectorEnv(num_envs=2, arm_options=options)
        v.reset(seed=3)
        obs.append(v.step(np.full((2, 3), 0.2))[0])
        v.close()
    for o in obs[1:]:
        np.testing.assert_array_equal(o, obs[0])


@pytest.mark.parametrize("value, match", [
    ("abc", "reset options initial_position must be real numbers of shape"),
    ({"q": 1}, "reset options initial_position must be real numbers of shape"),
    ([0.1j, 0, 0], "reset options initial_position .* dtype complex128"),
    (["a", "b", "c"], "reset options initial_position .* dtype <U1"),
    ([[0.1, 0.0], [0.0]], "reset options initial_position must be real numbers of shape"),
    (np.zeros(4), r"reset options initial_position .* got shape \(4,\)"),
    ([np.nan, 0, 0], r"reset options initial_position\[0\]"),
    ([10**400, 0, 0], "reset options initial_position"),
])
def test_reset_options_name_the_option_in_every_error(value, match, venv):
    with pytest.raises(ValueError, match=match):
        venv.reset(options={"initial_position": value})


@pytest.mark.parametrize("how", [copy.deepcopy, copy.copy, pickle.dumps],
                         ids=["deepcopy", "copy", "pickle"])
def test_a_copy_is_refused_with_a_clear_error(how, venv):
    with pytest.raises(TypeError, match="FaraAT2VectorEnv cannot be copied or pickled"):
        how(venv)
    venv.step(np.zeros((2, 3)))  # still usable


@pytest.mark.parametrize("kwargs, field", [
    ({"num_envs": 10**400}, "num_envs"), ({"num_envs": 2**16 + 1}, "num_envs"),
    ({"num_envs": 2, "max_episode_steps": 2**63}, "max_episode_steps"),
    ({"num_envs": 2, "max_episode_steps": 10**400}, "max_episode_steps")])
def test_a_count_beyond_its_range_is_refused_at_construction(kwargs, field):
    # Not an OverflowError at the first step (the compiled outcome counts in int64).
    with pytest.raises(ValueError, match=rf"{field} must be an integer in \[1, "):
        FaraAT2VectorEnv(**kwargs)


def test_one_initial_position_for_every_joint_is_taken_as_by_the_single_env(venv):
    single = FaraAT2Env()
    try:
        expected, _ = single.reset(seed=0, options={"initial_position": 0.1})
    finally:
        single.close()
    obs, _ = venv.reset(seed=0, options={"initial_position": 0.1})
    np.testing.assert_array_equal(obs, np.stack([expected] * 2))
