"""Hyperparameter ranges are TrainConfig's own validation: every way a config is built
(the YAML file, --set, a config.json read back, TrainConfig(...) in Python) gets them."""

from __future__ import annotations

import pytest

from agents.config import TrainConfig

BAD = [
    ("sac", {"learning_rate": -1}, r"hyperparameter learning_rate must be a finite number in \(0, 1\]"),
    ("sac", {"learning_rate": 0}, r"learning_rate .*\(0, 1\]"),
    ("sac", {"gamma": 2}, r"hyperparameter gamma must be a finite number in \[0, 1\], got 2"),
    ("sac", {"batch_size": 0}, r"hyperparameter batch_size must be an integer in \[1, inf\), got 0"),
    ("sac", {"batch_size": True}, r"batch_size must be an integer"),
    ("sac", {"tau": float("nan")}, r"hyperparameter tau must be a finite number in \(0, 1\], got nan"),
    ("sac", {"buffer_size": 0}, r"buffer_size"),
    ("sac", {"train_freq": 0}, r"train_freq"),
    ("sac", {"ent_coef": -0.1}, r"ent_coef must be a finite number in \[0, inf\)"),
    ("ppo", {"n_steps": 0}, r"n_steps"),
    ("ppo", {"gae_lambda": 1.5}, r"gae_lambda"),
    ("ppo", {"clip_range": 0}, r"clip_range"),
]


@pytest.mark.parametrize("algo, kwargs, match", BAD, ids=[str(b[1]) for b in BAD])
def test_train_config_refuses_out_of_range_hyperparameters(algo, kwargs, match):
    with pytest.raises(ValueError, match=match) as exc:
        TrainConfig(algo=algo, mode="pure", n_timesteps=10, algo_kwargs=kwargs)
    assert "(-inf, inf)" not in str(exc.value)


def test_train_config_refuses_too_many_envs():
    with pytest.raises(ValueError, match=r"n_envs must be an integer in \[1, 256\]"):
        TrainConfig(algo="sac", mode="pure", n_timesteps=10, n_envs=1000)


def test_train_config_keeps_sb3_forms_of_values():
    pytest.importorskip("stable_baselines3")
    TrainConfig(algo="sac", mode="pure", n_timesteps=10,
                algo_kwargs={"learning_rate": "lin_3e-4", "ent_coef": "auto_0.1",
                             "train_freq": [1, "episode"], "gamma": 0.99, "tau": 0.005})


def test_the_yaml_path_and_the_python_path_give_the_same_message():
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("yaml")
    from agents.train import load_hyperparams

    with pytest.raises(ValueError) as from_yaml:
        load_hyperparams("sac", "pure", overrides=["gamma=2"])
    with pytest.raises(ValueError) as from_python:
        TrainConfig(algo="sac", mode="pure", n_timesteps=10, algo_kwargs={"gamma": 2})
    assert str(from_yaml.value) == str(from_python.value)
