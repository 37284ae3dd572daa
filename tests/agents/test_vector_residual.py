"""The residual composition over the vector env against the agent's wrapper stack over
single envs (agents.wrappers.wrap_agent_env), and the SB3 VecEnv adapter."""

from __future__ import annotations

import numpy as np
import pytest

from agents.config import ResidualConfig
from agents.vector_residual import ResidualVectorEnv
from agents.wrappers import agent_features, wrap_agent_env
from fara_gym.env import FaraAT2Env
from fara_gym.kernels import HAVE_NUMBA, backend
from fara_gym.vector_env import FaraAT2VectorEnv

# Arms that end inside an agent step (truncation at 15.5 ms, a divergence), a payload, and
# a nominal model of their own (mismatch 0.4: a second base-controller group).
OPTIONS = [{"episode_length_s": 0.0155}, {"payload_mass": 10.0, "episode_length_s": 0.2},
           {"mismatch": 0.4, "disturbance_scale": 2.0}, {"max_velocity": 0.3}]
DESIGN = dict(action_repeat=10, scale=10.0, gate_error=0.001, action_penalty=0.01,
              log_error_weight=0.1, hide_residual=True)


# The same without the arm of a nominal model of its own: one base-controller group, the
# whole-array path of ResidualVectorEnv (no gather or scatter of arms).
ONE_GROUP = [{"episode_length_s": 0.0155}, {"payload_mass": 10.0, "episode_length_s": 0.2},
             {"disturbance_scale": 2.0}, {"max_velocity": 0.3}]


def _batched(mode, wrapper, steps, actions, options=OPTIONS, compiled=True):
    venv = ResidualVectorEnv(FaraAT2VectorEnv(num_envs=len(options), arm_options=options,
                                              autoreset_mode="Disabled"),
                             mode=mode, config=ResidualConfig(**wrapper))
    assert venv._one_group is (options is ONE_GROUP)
    # The compiled loops of the substep arithmetic (agents.composition, the default
    # with numba) or the same functions on whole arrays: both must be the per-env wrappers.
    assert venv._compiled is (backend() == "numba")
    venv._compiled = compiled and HAVE_NUMBA
    obs, _ = venv.reset(seed=3)
    rec = {"obs": [obs], "reward": [], "done": [], "final": []}
    for k in range(steps):
        obs, r, term, trunc, info = venv.step(actions[k])
        rec["obs"].append(obs)
        rec["reward"].append(r)
        rec["done"].append(term | trunc)
        rec["final"].append([info["final_obs"][i] if "final_obs" in info and info["_final_obs"][i]
                             else None for i in range(len(options))])
    venv.close()
    return rec


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("mode, space", [("residual", "decoupled"), ("residual", "torque"),
                                         ("residual", "acceleration"), ("pure", "torque")])
def test_arm_i_is_the_single_env_wrapper_bit_for_bit(mode, space, compiled):
    wrapper = dict(DESIGN, residual_space=space) if mode == "residual" else {"scale": 300.0}
    _compare_with_single_envs(mode, wrapper, compiled=compiled)


# The options the RL study added (agents.wrappers.ResidualAction / RewardShaping /
# AgentObservation), each at several values, alone and all together. The arms' episodes
# (15.5 ms, 0.2 s, a divergence) put resets inside the 0.4 s compared; active_after_s and
# the gate's dead band are chosen so that both the zero and the active residual occur.
OPTION_CASES = {
    "gate_floor=2e-4": dict(gate_error=0.001, gate_floor=2e-4),
    "gate_floor=0.05": dict(gate_error=0.005, gate_floor=0.05),
    "active_after_s=0.005": dict(active_after_s=0.005),
    "active_after_s=0.1": dict(active_after_s=0.1),
    "residual_filter_s=0.002": dict(residual_filter_s=0.002),
    "residual_filter_s=0.05": dict(residual_filter_s=0.05),
    "gate_floor=per_joint": dict(gate_error=0.001, gate_floor=(2e-4, 0.05, 1e-3)),
    "restoring_only": dict(restoring_only=True),
    "restoring_only+gate_floor": dict(restoring_only=True, gate_error=0.001, gate_floor=2e-4),
    "features=no_time": dict(features="no_time"),
    "termination_penalty=5": dict(termination_penalty=5.0),
    "termination_penalty=100_unshaped": dict(termination_penalty=100.0, action_penalty=0.0,
                                             log_error_weight=0.0),
    "all": dict(gate_error=0.001, gate_floor=(2e-4, 5e-4, 1e-4), active_after_s=0.005,
                residual_filter_s=0.01, restoring_only=True, features="no_time",
                termination_penalty=5.0),
}


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("case", list(OPTION_CASES))
@pytest.mark.parametrize("space", ["decoupled", "torque"])
def test_every_residual_option_is_batched_bit_for_bit(case, space, compiled):
    from agents.vector_residual import UNBATCHED_OPTIONS, unbatched_reason

    wrapper = dict(DESIGN, residual_space=space, **OPTION_CASES[case])
    assert UNBATCHED_OPTIONS == {} and unbatched_reason(ResidualConfig(**wrapper)) is None
    _compare_with_single_envs("residual", wrapper, compiled=compiled)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("case", ["plain", "gate_floor=2e-4", "gate_floor=0.05", "all"])
@pytest.mark.parametrize("space", ["decoupled", "acceleration", "torque"])
def test_one_group_of_arms_is_batched_bit_for_bit(case, space, compiled):
    # Arms of one nominal model: the base controller and the residual map over whole
    # arrays, with the gate closing on some rows (the gather path) or on none; the base
    # controller's input made by the compiled shaping step (hide_residual).
    wrapper = dict(DESIGN, residual_space=space, **OPTION_CASES.get(case, {}))
    _compare_with_single_envs("residual", wrapper, ONE_GROUP, compiled=compiled)


def test_the_options_change_the_batched_run():
    # The comparison above cannot pass by ignoring an option on both sides: each option
    # changes the batched rewards or observations (against the same design without it).
    steps, n = 40, len(OPTIONS)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(steps, n, 3))
    plain = _batched("residual", DESIGN, steps, actions)
    for case in ("gate_floor=2e-4", "gate_floor=per_joint", "active_after_s=0.005",
                 "residual_filter_s=0.002", "restoring_only", "termination_penalty=5"):
        other = _batched("residual", dict(DESIGN, **OPTION_CASES[case]), steps, actions)
        assert not (np.array_equal(np.array(other["reward"]), np.array(plain["reward"]))
                    and np.array_equal(np.array(other["obs"]), np.array(plain["obs"]))), case
    no_time = _batched("residual", dict(DESIGN, features="no_time"), steps, actions)
    assert no_time["obs"][0].shape == (n, 18) and plain["obs"][0].shape == (n, 20)


def _compare_with_single_envs(mode, wrapper, arms=OPTIONS, compiled=True):
    steps, n = 40, len(arms)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(steps, n, 3))
    batch = _batched(mode, wrapper, steps, actions, arms, compiled)
    done = np.array(batch["done"])
    assert done[:, 0].sum() >= 10 and done[:, 3].any()  # ends inside agent steps happened
    for i, options in enumerate(arms):
        env = wrap_agent_env(FaraAT2Env(**options), mode, ResidualConfig(**wrapper))
        obs, _ = env.reset(seed=3 + i)
        obs_rec, rewards = [obs], []
        for k in range(steps):
            obs, r, term, trunc, _ = env.step(actions[k, i])
            rewards.append(r)
            assert (term or trunc) == done[k, i]
            if term or trunc:
                np.testing.assert_array_equal(batch["final"][k][i], obs)
                obs, _ = env.reset()
            obs_rec.append(obs)
        env.close()
        np.testing.assert_array_equal(np.array(batch["obs"])[:, i], np.array(obs_rec))
        np.testing.assert_array_equal(np.array(batch["reward"])[:, i], np.array(rewards))


def test_agent_features_of_a_batch_are_those_of_each_row():
    rng = np.random.default_rng(1)
    obs = rng.normal(0, 1, size=(50, 19))
    obs[:, 18] = rng.uniform(0, 30, size=50)
    tau = rng.normal(0, 100, size=(50, 3))
    scale = np.array([10.0, 20.0, 30.0])
    batch = agent_features(obs, tau, scale)
    for i in range(50):
        np.testing.assert_array_equal(batch[i], agent_features(obs[i], tau[i], scale))


def test_the_residual_vector_env_needs_disabled_autoreset_and_valid_options():
    with pytest.raises(ValueError, match="DISABLED"):
        ResidualVectorEnv(FaraAT2VectorEnv(num_envs=2))
    inner = FaraAT2VectorEnv(num_envs=2, autoreset_mode="Disabled")
    with pytest.raises(ValueError, match="mode"):
        ResidualVectorEnv(inner, mode="hybrid")
    with pytest.raises(ValueError, match="residual_space"):
        ResidualVectorEnv(inner, config=ResidualConfig(residual_space="joint"))
    venv = ResidualVectorEnv(inner)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        venv.step(np.zeros((3, 3)))
    venv.close()


def _assert_same_info(a, b, where):
    assert a.keys() == b.keys(), where
    for key in a:
        if isinstance(a[key], dict):
            _assert_same_info(a[key], b[key], f"{where}[{key}]")
        elif isinstance(a[key], np.ndarray) and a[key].dtype == object:
            assert len(a[key]) == len(b[key]), (where, key)
            for x, y in zip(a[key], b[key]):  # final_obs rows (None for arms that ran on)
                np.testing.assert_array_equal(x, y, err_msg=f"{where}[{key}]")
        else:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{where}[{key}]")


@pytest.mark.parametrize("mode", ["residual", "pure"])
def test_the_direct_substeps_return_the_vector_env_steps_infos(mode):
    # Over the vector env itself ResidualVectorEnv takes FaraAT2VectorEnv.substep (info
    # built only for the substeps it returns); over a wrapper of it, each wrapped step with
    # its info. Every returned value and info, final_info of arms that ended inside an
    # agent step included, must be the same.
    import gymnasium as gym

    wrapper = DESIGN if mode == "residual" else {"scale": 300.0}
    runs = []
    for wrap in (False, True):
        inner = FaraAT2VectorEnv(num_envs=len(OPTIONS), arm_options=OPTIONS,
                                 autoreset_mode="Disabled")
        venv = ResidualVectorEnv(gym.vector.VectorWrapper(inner) if wrap else inner,
                                 mode=mode, config=ResidualConfig(**wrapper))
        assert venv._direct is not wrap
        rec = [venv.reset(seed=3)[0]]
        actions = np.random.default_rng(0).uniform(-1, 1, size=(40, len(OPTIONS), 3))
        rec += [venv.step(a) for a in actions]
        venv.close()
        runs.append(rec)
    direct, wrapped = runs
    np.testing.assert_array_equal(direct[0], wrapped[0])
    ended = 0
    for k, (a, b) in enumerate(zip(direct[1:], wrapped[1:])):
        for x, y in zip(a[:4], b[:4]):
            np.testing.assert_array_equal(x, y)
        _assert_same_info(a[4], b[4], f"step {k}")
        ended += "final_info" in a[4]
    assert ended >= 10  # arm 0's 15.5 ms episodes end inside agent steps


def test_substep_needs_disabled_autoreset_and_is_step_without_info():
    venv = FaraAT2VectorEnv(num_envs=2)
    venv.reset(seed=0)
    with pytest.raises(RuntimeError, match="DISABLED"):
        venv.substep(np.zeros((2, 3)))
    venv.close()
    a = np.random.default_rng(4).uniform(-1, 1, size=(20, 2, 3))
    one, two = (FaraAT2VectorEnv(num_envs=2, autoreset_mode="Disabled",
                                 arm_options=[{}, {"max_velocity": 0.3}]) for _ in range(2))
    one.reset(seed=1)
    two.reset(seed=1)
    for k in range(20):
        obs, reward, term, trunc, info = one.step(a[k])
        obs2, reward2, term2, trunc2, _ = two.substep(a[k])
        for x, y in ((obs, obs2), (reward, reward2), (term, term2), (trunc, trunc2)):
            np.testing.assert_array_equal(x, y)
        _assert_same_info(info, two.substep_info(term2), f"step {k}")
    assert term.any()  # the 0.3 rad/s arm diverged: its termination_reason was compared
    one.close()
    two.close()


def test_sb3_adapter_matches_dummy_vec_env():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.sb3_vec import SB3VecEnv

    opts = OPTIONS[:2]
    wrapper = dict(DESIGN, residual_space="decoupled")
    ours = SB3VecEnv(ResidualVectorEnv(
        FaraAT2VectorEnv(num_envs=2, arm_options=opts, autoreset_mode="Disabled"),
        config=ResidualConfig(**wrapper)))
    theirs = DummyVecEnv([lambda o=o: wrap_agent_env(FaraAT2Env(**o), "residual",
                                                     ResidualConfig(**wrapper)) for o in opts])
    for venv in (ours, theirs):
        venv.seed(5)
    o1, o2 = ours.reset(), theirs.reset()
    np.testing.assert_array_equal(o1, o2)
    actions = np.random.default_rng(2).uniform(-1, 1, size=(30, 2, 3)).astype(np.float32)
    for a in actions:
        o1, r1, d1, i1 = ours.step(a)
        o2, r2, d2, i2 = theirs.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for k in np.flatnonzero(d1):
            np.testing.assert_array_equal(i1[k]["terminal_observation"], i2[k]["terminal_observation"])
            assert i1[k]["TimeLimit.truncated"] == i2[k]["TimeLimit.truncated"]
    assert d1.dtype == bool and ours.get_attr("dt") == [0.001, 0.001]
    ends = [info["episode"] for info in i1 if "episode" in info]  # Monitor's statistics
    assert ends and all(e["l"] >= 1 for e in ends)
    ours.close()
    theirs.close()


@pytest.mark.slow
def test_batched_training_is_the_per_env_training_bit_for_bit(tmp_path):
    """PPO with n_envs=2 through the one-world vector env and through SB3's DummyVecEnv of
    single envs: the same observations, rewards and dones, so the same trained weights."""
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO

    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.sb3_vec import SB3VecEnv
    from agents.train import build_vec_env, train

    from agents.train import load_hyperparams
    from agents.vector_residual import UNBATCHED_OPTIONS

    # The options the batched stack does not implement, switched off (with any of them on,
    # training takes the per-env path: test_unbatched_options_take_the_per_env_path).
    plain = [f"env_kwargs.{k}={v}" for k, v in UNBATCHED_OPTIONS.items()]
    cfg = load_hyperparams("ppo", "residual", overrides=plain)
    for batched, cls in ((True, SB3VecEnv), (False, DummyVecEnv)):  # the two paths differ
        venv = build_vec_env("paper", cfg, 0, 2, batched)
        assert isinstance(venv, cls)
        venv.close()
    fast = ["env_kwargs.episode_length_s=0.3", "n_steps=32", "batch_size=32", "n_epochs=1",
            "policy_kwargs.net_arch=[8, 8]", *plain]
    weights = {}
    for batched in (True, False):
        out = tmp_path / str(batched)
        train("residual", "ppo", 128, seed=0, out=out, scenario="paper+payload",
              overrides=fast, eval_freq=10_000, checkpoint_freq=10_000, progress_bar=False,
              n_envs=2, batched=batched)
        weights[batched] = PPO.load(str(out / "model.zip"), device="cpu").policy.state_dict()
    for key, value in weights[True].items():
        assert torch.equal(value, weights[False][key]), key
    import json

    assert json.loads((tmp_path / "True" / "config.json").read_text())["hyperparams"]["n_envs"] == 2




@pytest.mark.parametrize("option, value", [("gate_floor", 0.005), ("active_after_s", 1.5),
                                           ("residual_filter_s", 0.2), ("features", "no_time"),
                                           ("termination_penalty", 10.0), ("restoring_only", True)])
def test_residual_options_train_on_the_batched_path(option, value):
    """Every option the RL study uses keeps `fara-gym train --n-envs N` on the one-world
    batched stack (it used to fall back to SB3's per-env path)."""
    pytest.importorskip("stable_baselines3")
    from agents.sb3_vec import SB3VecEnv
    from agents.train import build_vec_env, load_hyperparams

    overrides = [f"env_kwargs.{option}={value}"]
    if option == "gate_floor":
        overrides.append("env_kwargs.gate_error=0.005")
    cfg = load_hyperparams("ppo", "residual", overrides=overrides)
    said = []
    venv = build_vec_env("paper", cfg, 0, 2, True, log=said.append)
    try:
        assert isinstance(venv, SB3VecEnv) and not said, said
        stack = venv.venv  # the ResidualVectorEnv under the adapter
        if option == "residual_filter_s":
            assert stack._composition.p.gain == 1.0 - np.exp(-1e-3 / value)
        elif option == "features":
            assert venv.observation_space.shape == (18,)
        else:
            assert np.all(np.asarray(getattr(stack.config, option)) == value)
    finally:
        venv.close()
