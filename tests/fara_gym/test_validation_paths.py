"""Every entry point of a value goes through ``fara_gym.validation``: the same seed range
everywhere (env, vector env, sampled-episode env), one range per field, bools refused as
numbers, integer bounds printed as integers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import fara_gym  # noqa: F401  (registers FaraAT2-v0)
from fara_gym.validation import SEED_MAX, ValidationError, check_int, check_number, check_seed

SEED_RANGE = "[0, 4294967295]"
BAD_SEEDS = [-1, 1.5, "3", True, np.bool_(True), 2**32, 2**40, float("nan"), [1]]


def test_integer_bounds_print_as_integers_and_no_range_means_no_range_text():
    with pytest.raises(ValidationError, match=r"x must be an integer in \[0, 4294967295\], got -1"):
        check_seed("x", -1)
    with pytest.raises(ValidationError, match=r"in \[1, 100000\]"):
        check_int("n", 0, 1, 100_000)
    with pytest.raises(ValidationError) as exc:
        check_number("tau", float("nan"))
    assert "inf" not in str(exc.value) and "tau must be a finite number, got nan" in str(exc.value)


@pytest.fixture(scope="module")
def env():
    e = gym.make("FaraAT2-v0")
    yield e
    e.close()


@pytest.mark.parametrize("seed", BAD_SEEDS, ids=repr)
def test_env_reset_refuses_a_bad_seed_with_a_value_error_naming_the_range(env, seed):
    with pytest.raises(ValueError, match=rf"seed must be an integer in \[0, {SEED_MAX}\]"):
        env.reset(seed=seed)


def test_env_reset_takes_the_whole_seed_range_and_gymnasium_check_env_passes(env):
    from gymnasium.utils.env_checker import check_env

    for seed in (0, SEED_MAX, np.int64(7), np.uint32(SEED_MAX), None):
        env.reset(seed=seed)
    check_env(env.unwrapped, skip_render_check=True)


@pytest.fixture(scope="module")
def venv():
    from fara_gym.vector_env import FaraAT2VectorEnv

    v = FaraAT2VectorEnv(num_envs=2)
    yield v
    v.close()


@pytest.mark.parametrize("seed", [-1, 1.5, "3", True, 2**32, 2**40, [1], [1, 2, 3], [1, True],
                                  [1, -1], [1, 2**32], np.array([1.5, 2.0])], ids=repr)
def test_vector_env_reset_refuses_a_bad_seed_or_seed_list(venv, seed):
    with pytest.raises(ValueError, match=r"seed"):
        venv.reset(seed=seed)


def test_vector_env_seeds_in_range_and_its_last_arm_too(venv):
    for seed in (0, 5, np.int64(5), [3, None], (1, 2), np.array([1, 2]), [SEED_MAX, 0], None):
        venv.reset(seed=seed)
    venv.reset(seed=SEED_MAX - 1)  # arms get SEED_MAX - 1 and SEED_MAX
    with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 4294967294\] with 2 arms"):
        venv.reset(seed=SEED_MAX)  # the second arm would get 2**32


@pytest.mark.parametrize("kwargs, match", [
    ({"num_envs": 0}, r"num_envs must be an integer in \[1, 65536\], got 0"),
    ({"num_envs": True}, r"num_envs must be an integer"),
    ({"num_envs": 2.0}, r"num_envs must be an integer"),
    ({"max_episode_steps": 0}, r"max_episode_steps must be an integer in \[1, 4611686018427387904\]"),
    ({"max_episode_steps": True}, r"max_episode_steps must be an integer"),
])
def test_vector_env_sizes_are_validated(kwargs, match):
    from fara_gym.vector_env import FaraAT2VectorEnv

    with pytest.raises(ValueError, match=match):
        FaraAT2VectorEnv(**kwargs)


@pytest.mark.parametrize("mismatch", [1, 1.0, 2, -0.1, float("nan"), True])
def test_mismatch_has_one_check_with_its_true_range(mismatch):
    from fara_gym.env import FaraAT2Env

    with pytest.raises(ValueError) as exc:
        FaraAT2Env(mismatch=mismatch)
    assert r"mismatch must be" in str(exc.value) and "[0, 1)" in str(exc.value), exc.value


@pytest.mark.parametrize("value", [0, -1, float("nan"), float("inf"), True, "1"])
def test_model_scale_and_factor_refuse_bad_values(value):
    from fara_gym.model import RobotModel

    with pytest.raises(ValueError, match=r"scale must be .*\(0, inf\)"):
        RobotModel(scale=value)
    with pytest.raises(ValueError, match=r"factor must be .*\(0, inf\)"):
        RobotModel().scaled(value)


@pytest.mark.parametrize("sign", [True, False, np.bool_(True), "1", 0.5, 0, float("nan")], ids=repr)
def test_afxtsmc_kappa3_sign_refuses_bools_and_other_values(sign):
    from controllers import AFxTSMCConfig

    with pytest.raises(ValueError, match=r"kappa3_sign must be"):
        AFxTSMCConfig(kappa3_sign=sign)
    AFxTSMCConfig(kappa3_sign=-1)
    AFxTSMCConfig(kappa3_sign=1.0)


@pytest.mark.parametrize("floor, match", [
    ([1e-5, 2e-5], r"gate_floor must be 3 numbers"),
    ("abc", r"gate_floor must be"),
    ([1e-5, 2e-5, True], r"gate_floor\[2\] must be a number"),
    ([1e-5, 2e-5, -1.0], r"gate_floor\[2\] must be a finite number in \[0, inf\)"),
])
def test_residual_gate_floor_is_checked_by_the_validation_module(floor, match):
    from agents.config import ResidualConfig

    with pytest.raises(ValueError, match=match):
        ResidualConfig(gate_floor=floor)


def test_video_recorder_sizes_and_rate_are_validated():
    pytest.importorskip("moviepy")
    from fara_gym.video import RealTimeVideo

    env = gym.make("FaraAT2-v0", render_mode="rgb_array")
    try:
        for kw, match in (({"fps": 0}, r"fps must be a finite number in \(0, 1000\]"),
                          ({"fps": True}, r"fps must be a number"),
                          ({"width": 8}, r"width must be an integer in \[16, 4096\]"),
                          ({"height": 240.0}, r"height must be an integer")):
            with pytest.raises(ValueError, match=match):
                RealTimeVideo(env, "/nonexistent/x.mp4", **kw)
    finally:
        env.close()


def test_sampled_episode_env_reset_refuses_a_bad_seed():
    from agents.suites import SampledEpisodeEnv
    import inspect

    assert "seed" in inspect.signature(SampledEpisodeEnv.reset).parameters
    env = SampledEpisodeEnv.__new__(SampledEpisodeEnv)  # the check runs before any work
    for seed in (-1, True, 2**32, "1"):
        with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 4294967295\]"):
            env.reset(seed=seed)
