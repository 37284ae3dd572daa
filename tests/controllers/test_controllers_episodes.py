"""Episode boundaries that cannot be got wrong (issue 13, item 1).

A controller starts a new episode in a slot when ``episode_start`` marks it or when the
slot's observation time goes back (to 0, or below the previous call's). Three loops over
two identical episodes each must give the same torques, bit for bit, in both episodes:
a plain ``predict(obs)`` loop with ``env.reset()`` in between (no ``episode_start`` at
all), SB3's VecEnv (same-step auto-reset, ``episode_start=dones``) and Gymnasium's vector
env with its default next-step auto-reset (``episode_start=done`` of the previous step,
which marks the *terminal* observation, one call too early). Before the time rule, the
first loop carried ATDC's integral and A4's adapted gains into episode 2 (issue 13: 437
and 10.6 N·m off) and the third kept A4 up to 2.7 N·m off for the whole episode.
"""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest

import fara_gym  # noqa: F401  (registers FaraAT2-v0)
from controllers import ATDC, FTSMC, NTSMC, AFxTSMC, ComputedTorque, ConventionalSMC

CONTROLLERS = [FTSMC, NTSMC, ATDC, AFxTSMC, ComputedTorque, ConventionalSMC]
STEPS = 150  # per episode: long enough for A3's integral and A4's θ̂ to move far from their start
make_env = functools.partial(gym.make, "FaraAT2-v0", max_episode_steps=STEPS)


def _plain_loop(cls):
    env = make_env()
    policy = cls.from_env(env)
    episodes = []
    for _ in range(2):
        obs, _ = env.reset(seed=0)
        actions = []
        for _ in range(STEPS):
            action, _ = policy.predict(obs)  # no episode_start: the time says it all
            actions.append(action)
            obs, *_ = env.step(action)
        episodes.append(np.array(actions))
    env.close()
    return episodes


def _sb3_same_step_loop(cls):
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([make_env])
    venv.seed(0)
    policy = cls.from_env(venv)
    obs, start = venv.reset(), np.ones(1, dtype=bool)
    actions = []
    for _ in range(2 * STEPS):
        action, _ = policy.predict(obs, episode_start=start)
        actions.append(action[0])
        obs, _, start, _ = venv.step(action)  # at the end: the next episode's first obs
    venv.close()
    return [np.array(actions[:STEPS]), np.array(actions[STEPS:])]


def _gymnasium_next_step_loop(cls):
    venv = gym.vector.SyncVectorEnv([make_env])  # default: AutoresetMode.NEXT_STEP
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    policy = cls.from_env(venv)
    obs, _ = venv.reset(seed=0)
    start, on_terminal = np.ones(1, dtype=bool), False
    actions = []
    while len(actions) < 2 * STEPS:
        action, _ = policy.predict(obs, episode_start=start)
        if not on_terminal:  # the env ignores the action chosen on a terminal observation
            actions.append(action[0])
        obs, _, terminated, truncated, _ = venv.step(action)
        start = terminated | truncated
        on_terminal = bool(start[0])
    venv.close()
    return [np.array(actions[:STEPS]), np.array(actions[STEPS:])]


LOOPS = {"plain_predict": _plain_loop, "sb3_same_step": _sb3_same_step_loop,
         "gymnasium_next_step": _gymnasium_next_step_loop}


@pytest.fixture(scope="module")
def reference():
    """Episode 1 of the plain loop for each controller (a fresh controller's first episode)."""
    return {cls: _plain_loop(cls)[0] for cls in CONTROLLERS}


@pytest.mark.parametrize("loop", list(LOOPS))
@pytest.mark.parametrize("cls", CONTROLLERS, ids=lambda c: c.__name__)
def test_two_identical_episodes_give_identical_torques_in_every_loop(cls, loop, reference):
    if loop == "sb3_same_step":
        pytest.importorskip("stable_baselines3")
    first, second = LOOPS[loop](cls)
    assert first.shape == second.shape == (STEPS, 3)
    np.testing.assert_array_equal(first, reference[cls])
    np.testing.assert_array_equal(second, reference[cls])


@pytest.mark.parametrize("cls", CONTROLLERS, ids=lambda c: c.__name__)
def test_time_going_back_restarts_only_that_slot(cls):
    # Two slots; slot 1 restarts at call 50 (its time goes back), slot 0 continues: slot 0
    # must be unaffected and slot 1 must equal a fresh controller fed the same episode.
    env = make_env()
    policy, fresh = cls.from_env(env), cls.from_env(env)
    obs, _ = env.reset(seed=0)
    seq = []
    for _ in range(100):
        seq.append(obs)
        action, _ = fresh.predict(obs)
        obs, *_ = env.step(action)
    env.close()
    fresh.reset()
    alone = np.array([fresh.predict(o)[0] for o in seq])
    batch = np.array([policy.predict(np.stack((seq[k], seq[k if k < 50 else k - 50])))[0]
                      for k in range(100)])
    np.testing.assert_array_equal(batch[:, 0], alone)
    np.testing.assert_array_equal(batch[50:, 1], alone[:50])
