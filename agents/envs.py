"""Entry points of the registered agent env ids, ``FaraAT2Residual-v0`` and ``FaraAT2Pure-v0``.

``gym.make("FaraAT2Residual-v0", scenario="payload", base="A4", scale=10.0, episode_length_s=6)``
builds a ``FaraAT2-v0`` env of the named scenario and stacks the agent's wrappers on it
(``agents.wrappers.wrap_agent_env``). Keyword arguments are ``scenario`` (a name of
``agents.scenarios.SCENARIOS``, default "paper"; ``"suite:train"``: a new episode of the
training distribution of ``agents.suites`` at every reset), the fields of
``agents.config.ResidualConfig`` and the options of ``FaraAT2Env``, one flat mapping: the
RL Zoo's ``env_kwargs``. ``agents/__init__.py`` registers the ids by these strings, so
``import agents`` does not import this module (Gymnasium imports it on ``make``).

Episodes are 30 s unless ``episode_length_s`` says otherwise (no ``TimeLimit`` counts agent
steps here: the env truncates on its own clock).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from agents.config import split_env_kwargs
from agents.scenarios import scenario_kwargs
from agents.suites import SampledEpisodeEnv, is_suite_scenario
from agents.wrappers import wrap_agent_env

DEFAULT_EPISODE_S = 30.0


def make_agent_env(mode: str, **env_kwargs: Any) -> gym.Env:
    """The wrapped env of ``mode`` ("residual" or "pure"); see the module docstring."""
    from fara_gym.env import FaraAT2Env

    scenario, config, env_options = split_env_kwargs(env_kwargs, mode)
    if is_suite_scenario(scenario or ""):
        # The training distribution: a new episode (plant, nominal model, reference) at
        # every reset, each built like any other scenario's env.
        if scenario != "suite:train":
            raise ValueError(f"only the training distribution can be trained on, got scenario {scenario!r}")
        rest = {k: v for k, v in env_kwargs.items() if k != "scenario"}
        return SampledEpisodeEnv(lambda opts: make_agent_env(mode, scenario="paper", **{**rest, **opts}))
    options = {**scenario_kwargs(scenario or "paper"), **env_options}
    options.setdefault("episode_length_s", DEFAULT_EPISODE_S)
    return wrap_agent_env(FaraAT2Env(**options), mode, config)


def make_residual(**env_kwargs: Any) -> gym.Env:
    """Entry point of ``FaraAT2Residual-v0``: residual RL on top of ``base`` (default A4)."""
    return make_agent_env("residual", **env_kwargs)


def make_pure(**env_kwargs: Any) -> gym.Env:
    """Entry point of ``FaraAT2Pure-v0``: the agent's action is the torque."""
    return make_agent_env("pure", **env_kwargs)
