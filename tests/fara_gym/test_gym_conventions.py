"""Gymnasium's conventions as a user meets them: the episode length that applies, the
observation inside its space, check_env, copies and pickles of the env, real-time video."""

from __future__ import annotations

import copy
import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import fara_gym  # noqa: F401
from fara_gym.env import FaraAT2Env


def _time_limits(env) -> list[int]:
    out = []
    while isinstance(env, gym.Wrapper):
        if isinstance(env, gym.wrappers.TimeLimit):
            out.append(env._max_episode_steps)
        env = env.env
    return out


@pytest.mark.parametrize("length", [31.0, 45.5, 60.0])
def test_episode_length_s_is_the_one_that_applies(length):
    # A registered 30 000-step TimeLimit used to cut every such episode at 30 s, silently.
    env = gym.make("FaraAT2-v0", episode_length_s=length)
    assert _time_limits(env) == [] and env.unwrapped.episode_length_s == length
    env.close()
    default = gym.make("FaraAT2-v0")
    assert default.unwrapped.episode_length_s == 30.0  # the paper's 30 s by default
    default.close()


@pytest.mark.parametrize("length_s, max_steps, steps", [(0.003, 10, 3), (0.010, 4, 4)])
def test_the_shorter_of_episode_length_and_max_episode_steps_ends_the_episode(length_s, max_steps, steps):
    env = gym.make("FaraAT2-v0", episode_length_s=length_s, max_episode_steps=max_steps)
    env.reset(seed=0)
    flags = [env.step(np.zeros(3))[3] for _ in range(steps)]
    assert flags == [False] * (steps - 1) + [True]
    env.close()


@pytest.mark.parametrize("kwargs", [{"max_velocity": 1.0}, {"max_velocity": 3.0},
                                    {"max_position": 0.4}, {"max_position": 1.0}])
def test_terminal_observation_of_a_run_away_arm_is_inside_the_space(kwargs):
    env = FaraAT2Env(**kwargs)  # zero torque: the arm falls until a bound stops it
    obs, _ = env.reset(seed=0)
    terminated = False
    for _ in range(5000):
        obs, _, terminated, _, info = env.step(np.zeros(3))
        if terminated:
            break
    assert terminated and info["termination_reason"]
    assert env.observation_space.contains(obs), (obs, info["termination_reason"])
    env.close()


def test_check_env_with_default_arguments_says_what_to_do_headless(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    env = gym.make("FaraAT2-v0")
    with pytest.raises(RuntimeError, match="skip_render_check=True"):
        check_env(env.unwrapped)  # the checker builds a "human" env, which needs a display
    env.close()


def test_the_readme_check_env_line_passes():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make("FaraAT2-v0").unwrapped, skip_render_check=True)


def _advance(env, n=150, seed=1):
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(n):
        env.step(rng.uniform(-0.05, 0.05, 3))


@pytest.mark.parametrize("kwargs", [{}, {"reference": "random", "initial_position_noise": 0.05},
                                    {"payload_mass": 10.0, "mismatch": 0.3}])
def test_deepcopy_is_an_independent_env_in_the_same_state(kwargs):
    env = FaraAT2Env(**kwargs)
    _advance(env)
    twin = copy.deepcopy(env)
    actions = np.random.default_rng(7).uniform(-0.05, 0.05, (100, 3))
    mine = [twin.step(a)[0] for a in actions]
    theirs = [env.step(a)[0] for a in actions]
    np.testing.assert_array_equal(mine, theirs)  # same state, same steps: bit for bit
    twin.step(np.ones(3))  # moves the copy only
    assert not np.array_equal(twin.step(np.zeros(3))[0], env.step(np.zeros(3))[0])
    twin.close()
    assert np.all(np.isfinite(env.step(np.zeros(3))[0]))  # the original's client is alive
    # A reset of the copy draws what the original would draw (the generator was copied).
    a, b = copy.deepcopy(env), copy.deepcopy(env)
    np.testing.assert_array_equal(a.reset()[0], b.reset()[0])
    env.close(), a.close(), b.close()


def test_pickled_env_continues_in_another_process():
    env = FaraAT2Env(reference="random")
    _advance(env)
    blob = pickle.dumps(env)
    actions = np.random.default_rng(3).uniform(-0.05, 0.05, (50, 3))
    expected = np.array([env.step(a)[0] for a in actions])
    env.close()
    code = ("import pickle, sys, numpy as np\n"
            "env, actions = pickle.loads(sys.stdin.buffer.read())\n"
            "np.save(sys.stdout.buffer, np.array([env.step(a)[0] for a in actions]))\n")
    out = subprocess.run([sys.executable, "-c", code], input=pickle.dumps((pickle.loads(blob), actions)),
                         capture_output=True, timeout=120)
    assert out.returncode == 0, out.stderr.decode()[-2000:]
    import io

    np.testing.assert_array_equal(np.load(io.BytesIO(out.stdout)), expected)


def test_copy_of_a_gui_env_is_refused():
    env = FaraAT2Env()
    env.render_mode = "human"  # as if made with a display; the refusal does not need one
    with pytest.raises(TypeError, match="human"):
        copy.deepcopy(env)
    with pytest.raises(TypeError, match="human"):
        pickle.dumps(env)
    env.render_mode = None
    env.close()


def test_wrapped_env_copies_too():
    env = gym.make("FaraAT2-v0", episode_length_s=1.0)
    _advance(env, 20)
    twin = copy.deepcopy(env)
    np.testing.assert_array_equal(twin.step(np.zeros(3))[0], env.step(np.zeros(3))[0])
    twin.close(), env.close()


# ---------------------------------------------------------------------- video
def test_real_time_video_has_one_frame_per_k_steps_at_the_matching_rate(tmp_path):
    pytest.importorskip("moviepy")
    from moviepy import VideoFileClip

    from fara_gym.video import RealTimeVideo

    path = tmp_path / "ep.mp4"
    for fps, every in ((25.0, 40), (30.0, 33)):
        env = RealTimeVideo(FaraAT2Env(episode_length_s=0.4, render_mode="rgb_array"), path, fps=fps)
        assert env.every == every and env.fps == pytest.approx(1.0 / (every * 1e-3), rel=1e-12)
        env.reset(seed=0)
        done = False
        while not done:
            _, _, te, tr, _ = env.step(np.zeros(3))
            done = te or tr
        n_frames = 1 + 400 // every  # the reset frame, then one every k steps
        assert path.is_file() and not env.frames
        clip = VideoFileClip(str(path))
        # Real time: the clip lasts n_frames / fps_clip = (0.4 s + one frame) of video.
        assert clip.fps == pytest.approx(env.fps, rel=1e-3)  # mp4 stores the rate rounded
        assert clip.duration == pytest.approx(n_frames / env.fps, abs=1.5 / env.fps)
        clip.close()
        env.close()


def test_video_needs_rgb_array_and_a_sane_rate():
    pytest.importorskip("moviepy")
    from fara_gym.video import RealTimeVideo

    with pytest.raises(ValueError, match="rgb_array"):
        RealTimeVideo(FaraAT2Env(), "x.mp4")
    for bad in (0.0, -5.0, 2000.0):
        with pytest.raises(ValueError, match="fps"):
            RealTimeVideo(FaraAT2Env(render_mode="rgb_array"), "x.mp4", fps=bad)


def test_render_fps_is_the_step_rate():
    # Gymnasium's RecordVideo keeps every step's frame and plays them at render_fps: with
    # one step per 1 ms that is real time only at 1000 fps.
    assert FaraAT2Env.metadata["render_fps"] == round(1.0 / FaraAT2Env.dt)
