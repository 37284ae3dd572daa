"""Resources, interrupted work, determinism across processes, fuzzing of the model."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from fara_gym.env import FaraAT2Env
from fara_gym.experiments.io import write_json, write_text
from fara_gym.model import RobotModel

CYCLES = 1000


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


@pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="needs Linux /proc")
def test_thousand_create_step_close_cycles_leak_nothing():
    for _ in range(50):  # warm-up: allocator pools and import-time caches settle
        with FaraAT2Env() as env:
            env.reset(seed=0)
            env.step(np.zeros(3))
    start = _rss_mib()
    clients = set()
    for _ in range(CYCLES):
        env = FaraAT2Env()
        env.reset(seed=0)
        env.step(np.zeros(3))
        clients.add(env._sim.client)
        env.close()
        env.close()  # idempotent
    growth = _rss_mib() - start
    from fara_gym.sim import idle_clients  # a closed env's world may be kept for the next env

    assert all(not pb.getConnectionInfo(c)["isConnected"] or c in idle_clients() for c in clients)
    # Measured: 0.0 MiB over 1000 cycles on this machine. One leaked PyBullet world with
    # the arm costs ≳100 KiB, so a per-cycle leak would show as ≥ 100 MiB; 16 MiB leaves
    # room for allocator noise and still catches any leak of ≥ 16 KiB per cycle.
    assert growth < 16.0, f"resident memory grew by {growth:.1f} MiB over {CYCLES} cycles"


def test_env_is_a_context_manager():
    with FaraAT2Env() as env:
        env.reset(seed=0)
        client = env._sim.client
    from fara_gym.sim import idle_clients  # a closed env's world may be kept for the next env

    assert not pb.getConnectionInfo(client)["isConnected"] or client in idle_clients()


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    path = tmp_path / "r.json"
    write_json(path, {"old": 1})

    class Boom:
        def __iter__(self):
            raise RuntimeError("killed mid-write")

    with pytest.raises(TypeError):
        write_json(path, {"new": Boom()})  # json.dump fails half way through
    assert json.loads(path.read_text()) == {"old": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]  # no temporary left behind
    write_text(path, "replaced")
    assert path.read_text() == "replaced"


def _wait_for(predicate, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_killed_reproduction_leaves_no_torn_file_and_resumes(tmp_path):
    out = tmp_path / "rep"
    cmd = [sys.executable, "-m", "fara_gym", "reproduce", "--out", str(out), "--duration", "2",
           "--jobs", "1", "--no-figures", "--experiments", "example2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert _wait_for(lambda: len(list((out / "runs").glob("*.json"))) >= 1, 120)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        proc.kill()
    finished = {p.stem: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    for p in (out / "runs").glob("*.json"):
        json.loads(p.read_text())  # every file that has its final name is complete
    assert len(finished) < 4, "the kill came too late to test anything"
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    results = json.loads((out / "results.json").read_text())
    assert set(results["example2"]["methods"]) == {"A1", "A2", "A3", "A4"}
    for name, mtime in finished.items():  # kept, not redone
        assert (out / "runs" / f"{name}.json").stat().st_mtime_ns == mtime


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_killed_training_resumes_from_its_latest_checkpoint(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "agent"
    base = [sys.executable, "-m", "fara_gym", "train", "--mode", "residual", "--algo", "sac",
            "--scenario", "paper", "--timesteps", "400", "--out", str(out), "--checkpoint-freq", "100",
            "--eval-freq", "10000", "--no-progress", "--set", "env.episode_length_s=0.3",
            "--set", "learning_starts=50", "--set", "policy_kwargs.net_arch=[16, 16]"]
    proc = subprocess.Popen(base, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert _wait_for(lambda: (out / "checkpoints" / "rl_model_200_steps.zip").exists(), 180)
        time.sleep(0.2)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        proc.kill()
    assert not (out / "model.zip").exists()
    done = subprocess.run([*base, "--resume"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    from stable_baselines3 import SAC

    assert SAC.load(str(out / "model.zip")).num_timesteps == 400


@pytest.mark.parametrize("method", ["A1", "A2", "A3", "A4", "CT"])
def test_subprocess_and_in_process_vector_envs_give_identical_trajectories(method):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from controllers import METHODS

    def make(i):
        return lambda: FaraAT2Env(reference="random", initial_position_noise=0.05)

    trajectories = []
    for cls in (DummyVecEnv, SubprocVecEnv):
        venv = cls([make(i) for i in range(3)])
        venv.seed(7)
        policy = METHODS[method].from_env(venv)
        obs = venv.reset()
        start = np.ones(3, dtype=bool)
        traj = [obs]
        for _ in range(300):
            action, _ = policy.predict(obs, episode_start=start)
            obs, _, dones, _ = venv.step(action)
            start = dones
            traj.append(obs)
        venv.close()
        trajectories.append(np.array(traj))
    np.testing.assert_array_equal(trajectories[0], trajectories[1])  # bit for bit


# ---------------------------------------------------------------- fuzzing the model
MODEL = RobotModel()
angles = arrays(np.float64, (3,), elements=st.floats(-np.pi, np.pi))
rates = arrays(np.float64, (3,), elements=st.floats(-20.0, 20.0))


@settings(max_examples=200, deadline=None)
@given(q=angles)
def test_mass_matrix_is_symmetric_positive_definite(q):
    w = MODEL.mass_matrix(q)
    np.testing.assert_allclose(w, w.T, rtol=0, atol=1e-14)  # symmetric up to summation order
    # The smallest eigenvalue over the workspace is ~0.79 kg·m²; far from 0.
    assert np.linalg.eigvalsh(w).min() > 0.1


@settings(max_examples=100, deadline=None)
@given(q=arrays(np.float64, (4, 3), elements=st.floats(-np.pi, np.pi)),
       qd=arrays(np.float64, (4, 3), elements=st.floats(-20.0, 20.0)))
def test_batch_equals_single_and_everything_is_finite(q, qd):
    w, h = MODEL.dynamics(q, qd)
    assert np.all(np.isfinite(w)) and np.all(np.isfinite(h))
    for i in range(4):
        wi, hi = MODEL.dynamics(q[i], qd[i])
        # Batched and single matmuls may sum in a different order: a few ulps of the
        # largest term (|h| ≲ 1e4 at 20 rad/s).
        np.testing.assert_allclose(w[i], wi, rtol=0, atol=1e-12)
        np.testing.assert_allclose(h[i], hi, rtol=0, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(q=angles, qd=rates)
def test_fast_path_equals_reference_path(q, qd):
    w, h = MODEL.dynamics(q, qd)
    w_ref, _, h_ref = MODEL.reference_dynamics(q, qd)
    # Two exact formulas in float64; measured agreement ~2e-14 on W and ~5e-13 on h.
    np.testing.assert_allclose(w, w_ref, rtol=0, atol=1e-11)
    np.testing.assert_allclose(h, h_ref, rtol=0, atol=1e-9)


# ---------------------------------------------------------------- divergence
def _unstable(env):
    from controllers import ControllerPolicy

    class AntiDamping(ControllerPolicy):
        # Deliberately destabilising: negative damping of 50 1/s on the velocity error, so
        # q̇ grows like e^(50 t) until the env's max_velocity ends the episode.
        def _control(self, m, reset):
            return m.torque(m.qdd_ref + 50.0 * m.e2 + 50.0 * m.e1)

    return AntiDamping.from_env(env)


def test_destabilising_controller_ends_the_episode_with_a_reason():
    env = FaraAT2Env()
    policy = _unstable(env)
    obs, _ = env.reset(seed=0)
    for k in range(5000):
        action, _ = policy.predict(obs)
        obs, _, terminated, _, info = env.step(np.clip(action, -1, 1))
        assert np.all(np.isfinite(obs))
        if terminated:
            break
    assert terminated and info["termination_reason"], "the runaway was not caught"
    env.close()


def test_evaluate_reports_divergence_instead_of_crashing(tmp_path, monkeypatch):
    pytest.importorskip("yaml")
    import controllers

    from agents.evaluate import evaluate

    class Unstable(controllers.ComputedTorque):
        @classmethod
        def from_env(cls, env, **kw):
            return _unstable(env)

    monkeypatch.setitem(controllers.METHODS, "UNSTABLE", Unstable)
    res = evaluate("paper", ["UNSTABLE", "A4"], [], episodes=1, out=tmp_path, duration_s=2.0,
                   progress=False)
    bad = res["candidates"]["UNSTABLE"]
    assert bad["terminated"] == 1 and bad["termination_reasons"]
    assert res["candidates"]["A4"]["terminated"] == 0
    assert "| UNSTABLE |" in (tmp_path / "evaluation.md").read_text()
