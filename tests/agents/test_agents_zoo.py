"""RL Zoo as a way to train: the shipped hyperparameter files in the Zoo's own format,
the registered agent env ids, the zero-initialised residual under ``rl_zoo3.train``, and
the configuration dataclasses that read the same files for ``fara-gym train``."""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

yaml = pytest.importorskip("yaml")  # pyyaml comes with the rl extra, not the core
pytest.importorskip("stable_baselines3")

import fara_gym  # noqa: E402,F401  (registers the ids)
from agents.config import MODES, ResidualConfig, TrainConfig  # noqa: E402
from agents.train import load_hyperparams  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
HP = ROOT / "agents" / "hyperparams"


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo"])
def test_shipped_files_are_zoo_format_and_load(algo):
    data = yaml.safe_load((HP / f"{algo}.yml").read_text())
    assert set(data) == set(MODES.values())  # top-level keys are env ids, as the Zoo reads them
    for mode, env_id in MODES.items():
        block = data[env_id]
        assert {"n_timesteps", "policy", "env_kwargs", "normalize"} <= set(block)
        assert not {"wrapper", "env", "normalize_obs"} & set(block)  # the old, non-Zoo keys
        cfg = load_hyperparams(algo, mode)
        assert cfg.n_timesteps == block["n_timesteps"] and cfg.mode == mode
        # The residual blocks name the zero-initialised policy; pure ones the plain MlpPolicy.
        assert cfg.policy.startswith("agents.policies.Residual") == (mode == "residual")


@pytest.mark.parametrize("override, match", [
    ("learning_rate=abc", "learning_rate must be a number in"),
    ("bogus_key=1", "unknown hyperparameter 'bogus_key'"),
    ("batch_size=2.5", "batch_size must be an integer"),
    ("n_envs=0", r"n_envs must be an integer in \[1, inf\), got 0"),
    ("n_timesteps=ten", "n_timesteps must be an integer"),
    ("normalize=maybe", "normalize must be true/false"),
    ("normalize.colour=1", r"normalize: unknown key\(s\) \['colour'\]"),
    ("env_kwargs.bogus=1", "unknown env_kwargs key"),
    ("env_kwargs.hide_residual=1", "hide_residual must be True or False"),
    ("env_kwargs.hide_residual='False'", "hide_residual must be True or False"),
    ("env_kwargs.action_repeat=0", r"action_repeat must be an integer in \[1, inf\), got 0"),
    ("env_kwargs.base=A9", "base must be one of"),
    ("env_kwargs.residual_space=jerk", "residual_space must be one of"),
    ("env_kwargs.scale=[1, 2]", "scale must be a number or 3 numbers"),
    ("noise_type=pink", "noise_type must be one of"),
    ("env=1", "unknown hyperparameter 'env'"),  # SAC's own argument, set by the trainer
])
def test_bad_keys_and_values_are_refused_with_their_name(override, match):
    with pytest.raises(ValueError, match=match):
        load_hyperparams("sac", "residual", overrides=[override])


def test_unknown_yaml_key_is_refused(tmp_path):
    block = yaml.safe_load((HP / "sac.yml").read_text())
    block["FaraAT2Residual-v0"]["colour"] = "red"
    path = tmp_path / "hp.yml"
    path.write_text(yaml.safe_dump(block))
    with pytest.raises(ValueError, match="unknown hyperparameter 'colour'"):
        load_hyperparams("sac", "residual", path=path)


def test_pure_mode_refuses_residual_only_options():
    with pytest.raises(ValueError, match="only apply to mode 'residual'"):
        load_hyperparams("sac", "pure", overrides=["env_kwargs.gate_error=0.001"])


def test_config_keys_are_the_dataclass_fields():
    # The wrapper options accepted in env_kwargs are exactly ResidualConfig's fields: a new
    # field is a new key without a second list to update.
    import dataclasses

    assert ResidualConfig.keys() == tuple(f.name for f in dataclasses.fields(ResidualConfig))
    cfg = load_hyperparams("sac", "residual", overrides=["env_kwargs.scale=[1.0, 2.0, 3.0]"])
    assert TrainConfig.from_block("sac", "residual", cfg.to_block()).to_block() == cfg.to_block()


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")  # checked on purpose
@pytest.mark.parametrize("env_id, kwargs", [
    ("FaraAT2Residual-v0", {}),
    ("FaraAT2Residual-v0", {"action_penalty": 0.01, "log_error_weight": 0.1, "gate_error": 1e-3,
                            "residual_space": "decoupled", "hide_residual": True, "scale": [5.0, 5.0, 10.0]}),
    ("FaraAT2Pure-v0", {"scale": [100.0, 300.0, 150.0], "scenario": "payload"})])
def test_registered_agent_env_ids_pass_gymnasium_check_env(env_id, kwargs):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, episode_length_s=0.05, **kwargs)
    try:
        # The wrappers are recreatable from env.spec (RecordConstructorArgs); the render
        # check is skipped for the reason of test_env.py (no display for "human").
        check_env(env.unwrapped, skip_render_check=True)
        check_env(env, skip_render_check=True)
        remade = env.spec.make()
        assert [type(w).__name__ for w in _stack(remade)] == [type(w).__name__ for w in _stack(env)]
        remade.close()
    finally:
        env.close()


def _stack(env):
    out = []
    while isinstance(env, gym.Wrapper):
        out.append(env)
        env = env.env
    return out


def test_the_agents_package_registers_its_ids_without_loading_rl_libraries():
    # `import agents` (what `gym.make("agents:...")` and the Zoo's --gym-packages do)
    # registers both ids by string: neither agents.envs nor torch or SB3 is loaded.
    code = ("import sys, agents, gymnasium as gym; print([gym.spec(i).entry_point for i in "
            "('FaraAT2Residual-v0', 'FaraAT2Pure-v0')]); print(sorted({'agents.envs', 'torch', "
            "'stable_baselines3'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split("\n")[-3:-1] == ["['agents.envs:make_residual', 'agents.envs:make_pure']", "[]"]


def test_gym_make_by_module_and_id_needs_no_prior_import():
    code = ("import gymnasium as gym; env = gym.make('agents:FaraAT2Residual-v0', episode_length_s=0.02);"
            "env.reset(seed=0); env.step(env.action_space.sample()); print(env.spec.id); env.close()")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split("\n")[-2] == "FaraAT2Residual-v0"


def _zoo(tmp_path: Path, env_id: str, extra: list[str]) -> Path:
    block = yaml.safe_load((HP / "sac.yml").read_text())[env_id]
    env_kwargs = {**block["env_kwargs"], "scenario": "paper", "episode_length_s": 0.3}
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "sac", "--env", env_id,
           "--gym-packages", "agents", "--conf-file", str(HP / "sac.yml"), "-n", "200",
           "--eval-freq", "-1", "--log-folder", str(tmp_path), "--seed", "0", "--device", "cpu",
           "-params", f"env_kwargs:{env_kwargs!r}", *extra]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=400, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    folder = tmp_path / "sac" / f"{env_id}_1"
    assert (folder / f"{env_id}.zip").is_file() and (folder / env_id / "vecnormalize.pkl").is_file()
    return folder


@pytest.mark.integration  # RL Zoo processes
@pytest.mark.slow  # two Zoo processes, ~30 s each on the shared 2-core machine
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_rl_zoo_trains_residual_and_the_untrained_residual_is_afxtsmc(tmp_path):
    """``python -m rl_zoo3.train`` with the shipped file, as the README prints it. With
    learning_starts above the run's 200 steps the network is never updated: the policy the
    Zoo built from the file's ``policy:`` name must then apply zero residual, so the agent's
    episode is AFxTSMC's, bit for bit."""
    pytest.importorskip("rl_zoo3")
    from stable_baselines3 import SAC

    from agents.evaluate import run_episode
    from agents.policies import ResidualSACPolicy
    from controllers import AFxTSMC
    from fara_gym.env import FaraAT2Env

    env_id = MODES["residual"]
    folder = _zoo(tmp_path, env_id, ["learning_starts:1000"])
    model = SAC.load(str(folder / f"{env_id}.zip"), device="cpu")
    assert isinstance(model.policy, ResidualSACPolicy)
    with open(folder / env_id / "vecnormalize.pkl", "rb") as f:
        norm = pickle.load(f)
    norm.training = False
    actions = []

    class Agent:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            action, _ = model.predict(norm.normalize_obs(obs), deterministic=True)
            actions.append(action)
            return action, None

    block = yaml.safe_load((HP / "sac.yml").read_text())[env_id]
    env = gym.make(env_id, **{**block["env_kwargs"], "scenario": "paper", "episode_length_s": 0.3})
    agent = run_episode(env, Agent(), seed=0)
    env.close()
    bare = FaraAT2Env(episode_length_s=0.3)
    base = run_episode(bare, AFxTSMC.from_env(bare), seed=0)
    bare.close()
    assert np.all(np.concatenate(actions) == 0.0)
    for key in ("rmse_transient", "chattering", "max_abs_error_steady", "simulated_s"):
        np.testing.assert_array_equal(agent[key], base[key])  # bit for bit

    # fara-gym evaluate reads the Zoo's run folder as it is (model, config.yml, normaliser).
    from agents.policy import AgentPolicy

    loaded = AgentPolicy(folder)
    assert loaded.mode == "residual" and loaded.wrapper_config.base == "A4"
    wrapped = loaded.wrap(FaraAT2Env(episode_length_s=0.3))
    again = run_episode(wrapped, loaded, seed=0)
    wrapped.close()
    for key in ("rmse_transient", "chattering", "max_abs_error_steady"):
        np.testing.assert_array_equal(again[key], base[key])


@pytest.mark.integration  # RL Zoo processes
@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_rl_zoo_trains_pure_mode(tmp_path):
    pytest.importorskip("rl_zoo3")
    from stable_baselines3 import SAC

    env_id = MODES["pure"]
    folder = _zoo(tmp_path, env_id, ["learning_starts:180", "batch_size:16"])  # 20 small updates
    model = SAC.load(str(folder / f"{env_id}.zip"), device="cpu")
    assert model.num_timesteps == 200 and model._n_updates > 0  # it trained, after step 180
    from agents.policy import AgentPolicy

    agent = AgentPolicy(folder)
    assert agent.mode == "pure" and agent.wrapper_config.scale == (100.0, 300.0, 150.0)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.parametrize("base", ["CT"])  # not the default A4: the name must travel
def test_config_json_rebuilds_the_agent_with_its_base_controller(tmp_path, base):
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.policy import AgentPolicy
    from agents.train import train
    from agents.wrappers import ResidualAction
    from controllers import METHODS
    from fara_gym.env import FaraAT2Env

    out = tmp_path / "agent"
    train("residual", "sac", 60, seed=0, out=out, scenario="paper",
          overrides=["env_kwargs.episode_length_s=0.1", "learning_starts=1000", f"env_kwargs.base={base}",
                     "policy_kwargs.net_arch=[8]"], eval_freq=1000, checkpoint_freq=1000, progress_bar=False)
    import json

    config = json.loads((out / "config.json").read_text())
    assert config["env_id"] == "FaraAT2Residual-v0" and config["hyperparams"]["env_kwargs"]["base"] == base
    agent = AgentPolicy(out)
    assert isinstance(agent.normalizer, VecNormalize)  # SB3's own, not a re-implementation
    env = agent.wrap(FaraAT2Env())
    layer = env
    while not isinstance(layer, ResidualAction):
        layer = layer.env
    assert type(layer.base) is METHODS[base]
    env.close()


@pytest.mark.parametrize("algo, mode", [("sac", "residual"), ("ppo", "residual"), ("ppo", "pure")])
def test_a_blocks_env_kwargs_split_as_the_module_function_splits_them(algo, mode):
    # TrainConfig.split_env_kwargs is the one place train, bench and the scripts read a
    # block's wrapper config and env options from; it must be split_env_kwargs itself.
    from agents.config import split_env_kwargs

    cfg = load_hyperparams(algo, mode)
    assert cfg.split_env_kwargs() == split_env_kwargs(cfg.env_kwargs, mode)
    scenario, config, env_options = cfg.split_env_kwargs()
    assert scenario == cfg.env_kwargs["scenario"] and "scenario" not in env_options
    assert isinstance(config, ResidualConfig)
