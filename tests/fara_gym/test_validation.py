"""One validation module (issue 15): ``fara_gym.validation`` is the only place that says
what a number, an integer, a flag, a choice or a known key is; the configurations of the
controllers and of the agents use it, and their errors name the field, the value and the
valid range or choices."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest

import fara_gym.validation as validation
from fara_gym import layers

ROOT = Path(__file__).resolve().parents[2]
HELPERS = ("check_bool", "check_number", "check_int", "check_seed", "check_vector3", "check_choice",
           "check_keys", "check_unique", "check_output_dir", "is_number")
# fara_app.cli keeps a same-named pass-through to validation.check_output_dir: the CLI
# imports nothing heavy at start-up, so it imports the module inside the function.
PASS_THROUGH = {("fara_app.cli", "check_output_dir")}


def test_no_module_defines_its_own_copy_of_a_validation_helper():
    own = []
    for module, path in layers.source_modules(ROOT).items():
        if module == "fara_gym.validation":
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in tree.body:
            if isinstance(node, ast.FunctionDef) and (node.name in HELPERS or node.name.lstrip("_") in HELPERS):
                if (module, node.name) not in PASS_THROUGH:
                    own.append(f"{module}.{node.name}")
    assert own == [], f"validation helpers defined outside fara_gym/validation.py: {own}"


@pytest.mark.parametrize("module", ["agents.config", "agents.wrappers", "agents.train", "controllers.config"])
def test_the_configurations_use_the_one_module(module):
    mod = pytest.importorskip(module) if module == "agents.train" else __import__(module, fromlist=["_"])
    used = [name for name in HELPERS if hasattr(mod, name)]
    assert used, f"{module} validates nothing through fara_gym.validation"
    for name in used:
        assert getattr(mod, name) is getattr(validation, name), f"{module}.{name} is not fara_gym.validation's"


# Each error names the field, the value given and the valid range or choices.
RESIDUAL_CASES = [
    ({"action_repeat": 0}, r"action_repeat must be an integer in \[1, inf\), got 0"),
    ({"action_repeat": 2.0}, r"action_repeat must be an integer in \[1, inf\), got 2.0"),
    ({"action_repeat": True}, r"action_repeat must be an integer in \[1, inf\), got True"),
    ({"scale": 0.0}, r"scale must be a finite number in \(0, inf\), got 0.0"),
    ({"scale": math.nan}, r"scale must be a finite number in \(0, inf\), got nan"),
    ({"scale": [1.0, -2.0, 3.0]}, r"scale must be a number or 3 numbers in \(0, inf\), got \[1.0, -2.0, 3.0\]"),
    ({"scale": [1.0, 2.0]}, r"scale must be a number or 3 numbers in \(0, inf\), got 2 values"),
    ({"scale": "20"}, r"scale must be a number or 3 numbers in \(0, inf\), got '20'"),
    ({"gate_error": 0.0}, r"gate_error must be a finite number in \(0, inf\), got 0.0"),
    ({"action_penalty": -1.0}, r"action_penalty must be a finite number in \[0, inf\), got -1.0"),
    ({"termination_penalty": "big"}, r"termination_penalty must be a number in \[0, inf\), got 'big'"),
    ({"hide_residual": "no"}, r"hide_residual must be True or False, got 'no'"),
    ({"hide_residual": 1}, r"hide_residual must be True or False, got 1"),
    ({"residual_space": "jerk"}, r"residual_space must be one of 'torque', 'acceleration', 'decoupled', got 'jerk'"),
    ({"features": 1}, r"features must be one of 'full', 'no_time', got 1"),
    ({"base": "A9"}, r"base must be one of .*'A4'.*, got 'A9'"),
]


@pytest.mark.parametrize("kwargs, match", RESIDUAL_CASES, ids=[str(k) for k, _ in RESIDUAL_CASES])
def test_residual_config_errors_name_field_value_and_range(kwargs, match):
    from agents.config import ResidualConfig

    with pytest.raises(ValueError, match=match):
        ResidualConfig(**kwargs)


def test_residual_config_unknown_keys_list_the_valid_ones():
    from agents.config import ResidualConfig

    with pytest.raises(ValueError, match=r"residual wrapper options: unknown key\(s\) \['colour'\]; "
                                         r"valid: \[.*'action_repeat'.*\]"):
        ResidualConfig.from_dict({"colour": "red", "scale": 20.0})


def test_residual_config_keeps_what_was_given_for_config_json():
    from agents.config import ResidualConfig

    # config.json records the scale as given: a scalar stays a scalar, 3 values a list.
    assert ResidualConfig(scale=20).to_dict()["scale"] == 20.0
    assert ResidualConfig(scale=[1, 2, 3]).to_dict()["scale"] == [1.0, 2.0, 3.0]
    assert ResidualConfig(action_repeat=5).action_repeat == 5


@pytest.mark.parametrize("kwargs, match", [
    ({"n_timesteps": 0}, r"n_timesteps must be an integer in \[1, inf\), got 0"),
    ({"n_envs": "2"}, r"n_envs must be an integer in \[1, inf\), got '2'"),
    ({"noise_std": -0.1}, r"noise_std must be a finite number in \[0, inf\), got -0.1"),
    ({"algo": "dqn"}, r"algo must be one of 'sac', 'td3', 'ppo', got 'dqn'"),
    ({"mode": "hybrid"}, r"mode must be one of 'residual', 'pure', got 'hybrid'"),
])
def test_train_config_errors_name_field_value_and_range(kwargs, match):
    from agents.config import TrainConfig

    # Each case fails before the algorithm's signature (and so SB3) is consulted.
    args = {"algo": "sac", "mode": "residual", "n_timesteps": 100, **kwargs}
    with pytest.raises(ValueError, match=match):
        TrainConfig(**args)


@pytest.mark.parametrize("value, match", [
    ("2", r"alpha1 must be a number in \(0, inf\), got '2'"),
    (True, r"alpha1 must be a number in \(0, inf\), got True"),
    (-1.0, r"alpha1 must be a finite number in \(0, inf\), got -1.0"),
    (math.inf, r"alpha1 must be a finite number in \(0, inf\), got inf"),
])
def test_controller_config_errors_use_the_same_rules(value, match):
    from controllers.ftsmc import FTSMCConfig

    with pytest.raises(ValueError, match=match):
        FTSMCConfig(alpha1=value)
