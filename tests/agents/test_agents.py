"""RL agents: the residual wrapper, zero-initialised actors, train/save/load/evaluate."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.evaluate import evaluate  # noqa: E402
from agents.policy import AgentPolicy  # noqa: E402
from agents.scenarios import SCENARIOS, scenario_kwargs  # noqa: E402
from agents.config import ResidualConfig  # noqa: E402
from agents.train import load_hyperparams, train  # noqa: E402
from agents.wrappers import OBS_DIM_AGENT, wrap_agent_env  # noqa: E402
from controllers import AFxTSMC  # noqa: E402


def ControllerActionWrapper(env, mode="residual", **options):  # noqa: N802
    """The agent's wrapper stack with ``ResidualConfig`` options (the tests' shorthand)."""
    return wrap_agent_env(env, mode, ResidualConfig(**options))
from fara_gym.env import FaraAT2Env  # noqa: E402
from fara_gym.experiments.rollout import rollout  # noqa: E402


@pytest.mark.parametrize("hide, space", [(False, "torque"), (True, "torque"), (True, "acceleration"),
                                         (True, "decoupled")])
def test_zero_residual_reproduces_afxtsmc_exactly(hide, space):
    env = FaraAT2Env()
    ref = rollout(env, AFxTSMC.from_env(env), 0.5)
    env.close()
    wrapped = ControllerActionWrapper(FaraAT2Env(), action_repeat=10,
                                      hide_residual=hide, residual_space=space)
    obs, _ = wrapped.reset(seed=0)
    assert obs.shape == (OBS_DIM_AGENT,) and obs.dtype == np.float32
    errors, torques = [], []
    for _ in range(50):  # 50 agent steps x 10 physics steps = 0.5 s
        obs, reward, term, trunc, info = wrapped.step(np.zeros(3))
        errors.append(info["substeps"]["tracking_error"])
        torques.append(info["substeps"]["applied_torque"])
    wrapped.close()
    # Bit for bit: the wrapper adds an exact 0 to the same torques, in the same order.
    np.testing.assert_array_equal(np.concatenate(errors), ref["e"][1:])
    np.testing.assert_array_equal(np.concatenate(torques), ref["u"])


def test_hidden_residual_is_absorbed_by_the_observer():
    # A slowly varying 5 N·m residual: seen by A4 it is an uncompensated disturbance
    # (measured steady RMSE 1e-2..1e-1 rad over 10 s); hidden, Observer 3 counts it in D
    # and A4 keeps its precision (measured 4e-7, 3e-7, 3e-6 rad).
    rmse = {}
    for hide in (False, True):
        w = ControllerActionWrapper(FaraAT2Env(), action_repeat=10,
                                    hide_residual=hide)
        w.reset(seed=0)
        errors = []
        for k in range(400):  # 4 s
            a = np.array([0.25, -0.25, 0.25]) * (1.0 + 0.5 * np.sin(2 * np.pi * 0.2 * k * 0.01))
            errors.append(w.step(a)[4]["substeps"]["tracking_error"])
        e = np.concatenate(errors)[1500:]
        rmse[hide] = np.sqrt(np.mean(e**2, axis=0))
        w.close()
    assert np.all(rmse[True] < 1e-5) and np.all(rmse[False] > 1e-3), rmse


def test_rewards_are_summed_over_repeated_steps():
    plain = FaraAT2Env()
    plain.reset(seed=0)
    wrapped = ControllerActionWrapper(FaraAT2Env(), mode="pure", action_repeat=5, scale=10.0)
    wrapped.reset(seed=0)
    a = np.array([0.5, -0.2, 0.1])
    expected = sum(plain.step(a * 10.0 / plain.torque_limit)[1] for _ in range(5))
    _, reward, _, _, info = wrapped.step(a)
    assert reward == pytest.approx(expected, rel=1e-12)  # the same floats, summed in the same order
    assert info["substeps"]["tracking_error"].shape == (5, 3)


def test_gate_fades_the_residual_where_tracking_is_precise():
    from fara_gym.plants import DEFAULT_PLANT, PLANTS
    from fara_gym.spaces import OBS

    q0 = PLANTS[DEFAULT_PLANT].reference().position(0.0)  # start on the reference: e = 0
    env = FaraAT2Env(initial_position=q0)
    wrapped = ControllerActionWrapper(env, action_repeat=1, gate_error=1e-3)
    wrapped.reset(seed=0)
    base = AFxTSMC.from_env(FaraAT2Env(initial_position=q0))
    # With e1 = 0 exactly, the gate is 0 and a full residual of 1 adds nothing.
    _, _, _, _, info = wrapped.step(np.ones(3))
    env2 = FaraAT2Env(initial_position=q0)
    obs, _ = env2.reset(seed=0)
    assert np.array_equal(obs[OBS.q], obs[OBS.q_ref])
    action, _ = base.predict(obs, episode_start=np.array([True]))
    np.testing.assert_array_equal(info["applied_torque"], action * env2.torque_limit)


@pytest.mark.parametrize("bad, match", [
    ({"mode": "hybrid"}, "mode"), ({"action_repeat": 0}, "action_repeat"),
    ({"scale": -1.0}, "scale"), ({"gate_error": 0.0}, "gate_error"),
    ({"action_penalty": -1.0}, "action_penalty"), ({"base": "A9"}, "base"),
    ({"hide_residual": "yes"}, "hide_residual"), ({"action_repeat": 2.5}, "action_repeat"),
    ({"scale": [1.0, 2.0]}, "scale"), ({"log_error_weight": float("nan")}, "log_error_weight")])
def test_wrapper_rejects_bad_options(bad, match):
    with pytest.raises(ValueError, match=match):
        ControllerActionWrapper(FaraAT2Env(), **bad)


def test_wrapper_rejects_nan_action():
    wrapped = ControllerActionWrapper(FaraAT2Env())
    wrapped.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        wrapped.step(np.array([np.nan, 0.0, 0.0]))


def test_scenarios_are_valid_env_options():
    for name in SCENARIOS:
        FaraAT2Env(**scenario_kwargs(name)).close()
    with pytest.raises(ValueError, match="unknown scenario"):
        scenario_kwargs("moon")


def test_hyperparameter_overrides_and_errors(tmp_path):
    hp = load_hyperparams("sac", "residual", overrides=["env_kwargs.action_repeat=20", "batch_size=64"])
    assert hp.env_kwargs["action_repeat"] == 20 and hp.algo_kwargs["batch_size"] == 64
    with pytest.raises(ValueError, match="unknown env_kwargs"):
        load_hyperparams("sac", "residual", overrides=["env_kwargs.colour=1"])
    bad = tmp_path / "bad.yml"
    bad.write_text("residual: [1, 2")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_hyperparams("sac", "residual", path=bad)
    with pytest.raises(ValueError, match="no mapping for FaraAT2Pure-v0"):
        load_hyperparams("sac", "pure", path=_write(tmp_path / "m.yml", "FaraAT2Residual-v0: {}\n"))
    with pytest.raises(ValueError, match="cannot read"):
        load_hyperparams("sac", "residual", path=tmp_path / "missing.yml")


def _write(path, text):
    path.write_text(text)
    return path


# A few hundred agent steps per algorithm and mode, then save, load, evaluate. Short
# episodes (0.3 s = 30 agent steps) and tiny networks keep all six under a minute.
FAST = ["env_kwargs.episode_length_s=0.3", "learning_starts=50", "policy_kwargs.net_arch=[16, 16]"]
FAST_PPO = ["env_kwargs.episode_length_s=0.3", "n_steps=64", "batch_size=32", "n_epochs=2",
            "policy_kwargs.net_arch=[16, 16]"]


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo"])
@pytest.mark.parametrize("mode", ["residual", "pure"])
def test_train_save_load_evaluate(tmp_path, algo, mode):
    out = tmp_path / f"{algo}_{mode}"
    overrides = FAST_PPO if algo == "ppo" else FAST
    train(mode, algo, 200, seed=0, out=out, scenario="paper", overrides=overrides,
          eval_freq=100, checkpoint_freq=100, progress_bar=False)
    for name in ("model.zip", "config.json", "vecnormalize.pkl"):
        assert (out / name).is_file()
    assert json.loads((out / "config.json").read_text())["algo"] == algo
    agent = AgentPolicy(out)
    res = evaluate("paper", ["A4"], [str(out)], episodes=1, out=tmp_path / "ev", duration_s=0.2,
                   progress=False)
    entry = res["candidates"][out.name]
    assert all(np.isfinite(entry["rmse_transient"]["mean"]))
    assert (tmp_path / "ev" / "evaluation.md").is_file()
    assert agent.config["mode"] == mode


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo"])
def test_zero_initialised_actor_applies_zero_residual(algo):
    import torch
    from stable_baselines3 import PPO, SAC, TD3

    from agents.policies import RESIDUAL_POLICIES
    from agents.train import make_env

    env = make_env("paper", "residual", {"action_repeat": 10})
    model = {"sac": SAC, "td3": TD3, "ppo": PPO}[algo](RESIDUAL_POLICIES[algo], env, seed=0, device="cpu")
    plain = {"sac": SAC, "td3": TD3, "ppo": PPO}[algo]("MlpPolicy", env, seed=0, device="cpu")
    # Only the zeroed layer differs from MlpPolicy's weights for the same seed.
    ours, theirs = model.policy.state_dict(), plain.policy.state_dict()
    differ = sorted(k for k in ours if not torch.equal(ours[k], theirs[k]))
    assert differ and all(torch.count_nonzero(ours[k]) == 0 for k in differ), differ
    obs = np.random.default_rng(0).normal(size=(5, OBS_DIM_AGENT)).astype(np.float32)
    action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, np.zeros((5, 3)))  # tanh(0) = 0 / clip(0) = 0 exactly
    env.close()


def test_resume_continues_from_latest_checkpoint(tmp_path):
    out = tmp_path / "run"
    train("residual", "sac", 100, seed=0, out=out, scenario="paper", overrides=FAST,
          eval_freq=1000, checkpoint_freq=50, progress_bar=False)
    train("residual", "sac", 150, seed=0, out=out, scenario="paper", overrides=FAST,
          eval_freq=1000, checkpoint_freq=50, resume=True, progress_bar=False)
    from stable_baselines3 import SAC

    assert SAC.load(str(out / "model.zip")).num_timesteps == 150
    with pytest.raises(ValueError, match="no checkpoint"):
        train("residual", "sac", 10, seed=0, out=tmp_path / "empty", scenario="paper",
              overrides=FAST, resume=True, progress_bar=False)


def test_agent_policy_rejects_bad_folders(tmp_path):
    with pytest.raises(ValueError, match="config.json"):
        AgentPolicy(tmp_path)
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        AgentPolicy(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"algo": "sac", "mode": "residual", "hyperparams": {}}))
    with pytest.raises(ValueError, match="no model.zip"):
        AgentPolicy(tmp_path)
    (tmp_path / "model.zip").write_bytes(b"torn")
    with pytest.raises(ValueError, match="cannot load"):
        AgentPolicy(tmp_path)


def test_scenario_mix_cycles_through_the_vector_env_slots():
    from agents.scenarios import scenario_names
    from agents.train import build_vec_env

    assert scenario_names("paper+payload") == ["paper", "payload"]
    with pytest.raises(ValueError, match="unknown scenario"):
        scenario_names("paper+moon")
    venv = build_vec_env("paper+payload", load_hyperparams("sac", "residual"), seed=0, n_envs=2)
    masses = list(venv.get_attr("payload_mass"))  # (arms of one world or one env per slot)
    venv.close()
    assert masses == [0.0, 10.0]


@pytest.mark.slow  # measured 5.9 s on the shared 2-core machine
def test_pretrained_agent_reproduces_its_readme_numbers():
    from pathlib import Path

    from agents.suite_eval import run_suite
    from agents.suites import suite

    folder = Path(__file__).resolve().parents[2] / "agents" / "pretrained" / "residual_sac"
    agent = AgentPolicy(folder)

    assert agent.config["mode"] == "residual" and agent.config["scenario"] == "suite:train"
    assert agent.config["timesteps"] == 20000 and agent.config["seed"] == 0
    # Trained and measured on the default plant with A4's default config (rho_res = 2e-7).
    episodes = {e.name: e for e in suite("test")}
    # The held-out payload episode of the README (13 s, default plant): A4's joint 3 peaks
    # at 9.5e-5 rad there, above the agent's 5.9e-5 floor, so the residual acts. The
    # simulation is deterministic, so only the README's rounding to 4 significant digits
    # (half a unit: 5e-4 relative) differs.
    res = run_suite([episodes["payload10_paper"]], [("agent", lambda env: (agent.wrap(env), agent))],
                    13.0, progress=False)["agent"]["payload10_paper"]
    assert not res["terminated"]
    np.testing.assert_allclose(res["rmse_steady"], [2.897e-07, 5.360e-07, 8.643e-06], rtol=5e-4)
    np.testing.assert_allclose(res["max_abs_error_steady"], [1.134e-06, 2.902e-06, 9.817e-05], rtol=5e-4)
    # On the paper's setup A4 stays inside the gate's dead bands after 1.5 s, so the agent is
    # AFxTSMC bit for bit (3 s suffice: the bound is per step).
    runs = run_suite([episodes["paper"]], [("agent", lambda env: (agent.wrap(env), agent)),
                                          ("A4", lambda env: (env, AFxTSMC.from_env(env)))], 3.0, progress=False)
    assert runs["agent"]["paper"] == runs["A4"]["paper"]


def test_acceleration_space_residual_goes_through_the_nominal_inertia():
    a = np.array([0.0, 0.0, 1.0])
    torques = []
    for action in (np.zeros(3), a):
        env = FaraAT2Env()
        w = ControllerActionWrapper(env, action_repeat=1, scale=5.0,
                                    residual_space="acceleration", hide_residual=True)
        w.reset(seed=0)
        torques.append(w.step(action)[4]["applied_torque"])
        q0 = np.array(env.initial_position)
        w_nom = env.nominal_model.mass_matrix(q0)
        w.close()
    # The first step's base torque is the same in both runs; the residual is Ŵ(q0)·(5·a)
    # (the gate is open: |e| ≥ 0.1 rad at the start). Equal up to the rounding of τ/τ_max·τ_max.
    np.testing.assert_allclose(torques[1] - torques[0], w_nom @ (5.0 * a), rtol=1e-12, atol=1e-10)
    with pytest.raises(ValueError, match="residual_space"):
        ControllerActionWrapper(FaraAT2Env(), residual_space="jerk")


def test_decoupled_residual_moves_only_its_own_joint():
    """A joint-3 residual in "decoupled" space: Δτ = Ŵ·diag(Ŵ⁻¹)·(5 N·m·e3). On the paper's
    plant Ŵ = 0.85·W exactly, so the true acceleration change W⁻¹Δτ is (W⁻¹)_33·5 on joint 3
    (what 5 N·m does to joint 3 in the coupled arm) and zero on joints 1–2."""
    a = np.array([0.0, 0.0, 1.0])
    qd, torques = [], []
    for action in (np.zeros(3), a):
        env = FaraAT2Env()
        w = ControllerActionWrapper(env, action_repeat=1, scale=5.0,
                                    residual_space="decoupled", hide_residual=True)
        w.reset(seed=0)
        info = w.step(action)[4]
        torques.append(info["applied_torque"])
        qd.append(w.unwrapped._sim.state()[1])
        q0 = np.array(env.initial_position)
        w_true, w_nom = env.model.mass_matrix(q0), env.nominal_model.mass_matrix(q0)
        w.close()
    np.testing.assert_allclose(torques[1] - torques[0], w_nom[:, 2] * 5.0 * np.linalg.inv(w_nom)[2, 2],
                               rtol=1e-12, atol=1e-10)
    # One 1 ms step from the same state: the velocity change is dt·W⁻¹Δτ. Joints 1–2 differ
    # only by rounding (|q̇| ≲ 1 rad/s, the step ~2.5e-14 relative, tests/fara_gym/test_env.py).
    dqd = qd[1] - qd[0]
    np.testing.assert_allclose(dqd[:2], 0.0, atol=1e-12)
    np.testing.assert_allclose(dqd[2], 1e-3 * 5.0 * np.linalg.inv(w_true)[2, 2], rtol=1e-9)

