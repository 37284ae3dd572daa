"""A controller fed observations that cannot be the env's says so once: behind an
observation or action wrapper (``from_env``), with a time that does not advance by dt or
a reference that does not move with its velocity (``predict``). The env's own
observations, on every reference and derivative mode, raise nothing."""

from __future__ import annotations

import re
import warnings

import gymnasium as gym
import numpy as np
import pytest

import controllers
from fara_gym.env import FaraAT2Env


def _run(env, name, steps=30, policy_env=None):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        policy = controllers.METHODS[name].from_env(policy_env or env)
        obs, _ = env.reset(seed=0)
        for _ in range(steps):
            action, _ = policy.predict(obs)
            obs, *_ = env.step(action)
    env.close()
    return [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]


@pytest.mark.parametrize("name", list(controllers.METHODS))
@pytest.mark.parametrize("options", [{}, {"reference": "random"}, {"reference_derivatives": "analytic"},
                                     {"payload_mass": 5.0, "mismatch": 0.2}],
                         ids=["paper", "random", "analytic", "payload"])
def test_the_env_s_own_observations_raise_no_warning(name, options):
    assert _run(FaraAT2Env(**options), name, steps=60) == []


def test_a_gymnasium_make_env_and_clip_action_raise_no_warning():
    assert _run(gym.make("FaraAT2-v0"), "A4") == []
    assert _run(gym.wrappers.ClipAction(FaraAT2Env()), "A4") == []


@pytest.mark.parametrize("wrap, what", [
    (lambda e: gym.wrappers.NormalizeObservation(e), "NormalizeObservation"),
    (lambda e: gym.wrappers.RescaleAction(e, -2.0, 2.0), "RescaleAction"),
    (lambda e: gym.wrappers.TransformObservation(e, lambda o: o * 2.0, e.observation_space),
     "TransformObservation"),
])
def test_a_controller_built_behind_a_transforming_wrapper_warns_once(wrap, what):
    messages = _run(wrap(FaraAT2Env()), "A4")
    assert len(messages) >= 1 and what in messages[0] and "from_env" in messages[0]
    assert len([m for m in messages if "from_env" in m]) == 1


class _SkipEveryOther(gym.Wrapper):
    """Steps the env twice per call: the controller sees every second observation."""

    def step(self, action):
        self.env.step(action)
        return self.env.step(action)


class _FrozenReference(gym.ObservationWrapper):
    """A reference that is not the env's: its position held at the first one seen."""

    def __init__(self, env):
        super().__init__(env)
        self.held = None

    def observation(self, obs):
        obs = obs.copy()
        if self.held is None or obs[18] == 0.0:
            self.held = obs[6:9].copy()
        obs[6:9] = self.held
        return obs


@pytest.mark.parametrize("wrap, match", [
    (gym.wrappers.NormalizeObservation, "the time advanced by"),
    (_SkipEveryOther, r"the time advanced by 0.002 s between two calls, not by dt = 0.001 s"),
    (_FrozenReference, "the reference position does not move with the reference velocity"),
])
def test_predict_warns_once_on_observations_that_cannot_be_the_env_s(wrap, match):
    # Built from the bare env (no from_env warning), then fed the wrapped observations.
    env = FaraAT2Env()
    messages = _run(wrap(env), "A4", steps=40, policy_env=env)
    assert len(messages) == 1 and "predict" in messages[0], messages
    assert re.search(match, messages[0]), messages[0]


def test_a_batch_of_the_env_s_observations_raises_no_warning():
    from fara_gym.vector_env import FaraAT2VectorEnv

    venv = FaraAT2VectorEnv(num_envs=3, max_episode_steps=25)  # resets inside the run
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        policy = controllers.METHODS["A4"].from_env(venv)
        obs, _ = venv.reset(seed=0)
        for _ in range(60):
            obs, *_ = venv.step(policy.predict(obs)[0])
    venv.close()
    assert [w for w in caught if issubclass(w.category, RuntimeWarning)] == []
    assert np.all(np.isfinite(obs))
