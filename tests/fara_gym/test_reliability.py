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


@pytest.mark.slow  # measured 5.2 s on the shared 2-core machine
def test_killed_reproduction_leaves_no_torn_file_and_resumes(tmp_path):
    out = tmp_path / "rep"
    cmd = [sys.executable, "-m", "fara_app", "reproduce", "--out", str(out), "--duration", "2",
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


@pytest.mark.slow  # measured 18 s on the shared 2-core machine
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_killed_training_resumes_from_its_latest_checkpoint(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "agent"
    base = [sys.executable, "-m", "fara_app", "train", "--mode", "residual", "--algo", "sac",
            "--scenario", "paper", "--timesteps", "400", "--out", str(out), "--checkpoint-freq", "100",
            "--eval-freq", "10000", "--no-progress", "--set", "env_kwargs.episode_length_s=0.3",
            "--set", "learning_starts=50", "--set", "policy_kwargs.net_arch=[16, 16]"]
    proc = subprocess.Popen(base, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert _wait_for(lambda: (out / "checkpoints" / "step_000000000240").exists(), 180)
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


@pytest.mark.slow  # measured 10-18 s per method on the shared 2-core machine
@pytest.mark.parametrize("method", ["A1", "A2", "A3", "A4", "CT"])
def test_subprocess_and_in_process_vector_envs_give_identical_trajectories(method):
    vec_env = pytest.importorskip("stable_baselines3.common.vec_env")  # the rl extra's VecEnvs
    DummyVecEnv, SubprocVecEnv = vec_env.DummyVecEnv, vec_env.SubprocVecEnv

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
def _anti_damping():
    from controllers import ControllerPolicy

    class AntiDamping(ControllerPolicy):
        # Deliberately destabilising: negative damping of 50 1/s on the velocity error, so
        # q̇ grows like e^(50 t) until the env's max_velocity ends the episode.
        def _control(self, m, reset):
            return m.torque(m.qdd_ref + 50.0 * m.e2 + 50.0 * m.e1)

    return AntiDamping


def _unstable(env):
    return _anti_damping().from_env(env)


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

    # ControllerPolicy's public methods are final: register the unstable class itself.
    monkeypatch.setitem(controllers.METHODS, "UNSTABLE", _anti_damping())
    res = evaluate("paper", ["UNSTABLE", "A4"], [], episodes=1, out=tmp_path, duration_s=2.0,
                   progress=False)
    bad = res["candidates"]["UNSTABLE"]
    assert bad["terminated"] == 1 and bad["termination_reasons"]
    assert res["candidates"]["A4"]["terminated"] == 0
    assert "| UNSTABLE |" in (tmp_path / "evaluation.md").read_text()


# ---------------------------------------------------------------- artefacts that verify themselves
def _reproduce_quiet(out, **kw):
    from fara_app.reproduce import reproduce

    kw = {"duration_s": 2.0, "experiments": ("example2",), "jobs": 1, "figures": False, **kw}
    return reproduce(out, **kw)


@pytest.fixture(scope="module")
def clean_reproduction(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean")
    results = _reproduce_quiet(out)
    return out, results


def _truncate(p):
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])


def _edit_json(p, change):
    rec = json.loads(p.read_text())
    change(rec)
    p.write_text(json.dumps(rec))


def _scale_first_rmse(rec):
    rec["metrics"]["rmse_steady"][0] *= 1.0 + 1e-12  # one number, barely changed


def _replace_by_folder(p):
    p.unlink()
    p.mkdir()
    (p / "inside").write_text("x")


CORRUPTIONS = [
    ("record garbage", "A1.json", lambda p: p.write_text("garbage{"), "not valid JSON"),
    ("record binary", "A1.json", lambda p: p.write_bytes(b"\xff\xfe\x00"), "not valid JSON"),
    ("record []", "A1.json", lambda p: p.write_text("[]"), "holds a list"),
    ("record empty object", "A1.json", lambda p: p.write_text("{}"), "lacks"),
    ("record missing key", "A1.json", lambda p: _edit_json(p, lambda r: r.pop("metrics")), "hash"),
    ("record missing trace hash", "A1.json", lambda p: _edit_json(p, lambda r: r.pop("trace")), "lacks trace"),
    ("record a folder", "A1.json", _replace_by_folder, "is a folder"),
    ("record one number changed", "A1.json", lambda p: _edit_json(p, _scale_first_rmse), "hash does not match"),
    ("record other duration", "A1.json",
     lambda p: _edit_json(p, lambda r: r["key"].update(duration_s=3.0)), "hash"),
    ("trace truncated", "A1.npz", _truncate, "hash differs"),
    ("trace missing", "A1.npz", lambda p: p.unlink(), "A1.npz is missing"),
    ("trace a folder", "A1.npz", _replace_by_folder, "A1.npz is a folder"),
    ("trace of another run", "A1.npz",
     lambda p: p.write_bytes((p.parent / "A2.npz").read_bytes()), "hash differs"),
]


@pytest.mark.parametrize("case, target, corrupt, note", CORRUPTIONS, ids=[c[0] for c in CORRUPTIONS])
def test_a_run_that_does_not_verify_is_redone_with_a_note(case, target, corrupt, note,
                                                           clean_reproduction, tmp_path, capsys):
    import shutil

    src, first = clean_reproduction
    out = tmp_path / "rep"
    shutil.copytree(src, out)
    capsys.readouterr()
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("A[234].*")}
    corrupt(out / "runs" / target)
    again = _reproduce_quiet(out)
    err = capsys.readouterr().err
    assert note in err and "rerunning A1" in err, err
    # A1 redone to the same numbers (deterministic) and the same trace bytes; the others reused.
    assert again["example2"] == _without_wall(first["example2"], again["example2"])
    rec = json.loads((out / "runs" / "A1.json").read_text())
    first_rec = json.loads((src / "runs" / "A1.json").read_text())
    assert rec["trace"]["sha256"] == first_rec["trace"]["sha256"]
    assert rec["metrics"] == first_rec["metrics"]
    assert {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("A[234].*")} == stamps
    # and it now verifies: a third reproduction reruns nothing
    _reproduce_quiet(out)
    assert "rerunning" not in capsys.readouterr().err


def _without_wall(expected, actual):
    # the redone run's wall time differs; everything else must be equal
    out = json.loads(json.dumps(expected))
    for name, m in out["methods"].items():
        m["wall_time_s"] = actual["methods"][name]["wall_time_s"]
    return out


def test_results_tables_and_figures_come_from_the_same_runs(clean_reproduction, tmp_path):
    import shutil

    pytest.importorskip("matplotlib")
    src, _ = clean_reproduction
    out = tmp_path / "rep"
    shutil.copytree(src, out)
    (out / "fig4_observers.png").write_bytes(b"an old figure of other runs")
    stale = [out / ".results.json.x1.tmp", out / "runs" / ".A1.npz.x2.tmp"]
    for p in stale:
        p.write_bytes(b"left by a kill")
    results = _reproduce_quiet(out, figures=True)
    data = json.loads((out / "results.json").read_text())
    assert data["runs_digest"] in (out / "tables.md").read_text()
    assert set(data["runs"]) == {"A1", "A2", "A3", "A4"}
    for name, digest in data["runs"].items():
        assert json.loads((out / "runs" / f"{name}.json").read_text())["record_sha256"] == digest
    # example1 was not part of this reproduction: its old figure is gone, not shown beside it
    assert not (out / "fig4_observers.png").exists()
    assert set(results["figures"]) == {p.name for p in out.glob("fig*.png")}
    assert not any(p.exists() for p in stale)


def test_a_second_reproduction_into_the_same_folder_is_refused(tmp_path):
    from fara_gym.experiments.io import folder_lock

    with folder_lock(tmp_path, "reproduction"):
        with pytest.raises(ValueError, match="in use by another fara-gym command"):
            _reproduce_quiet(tmp_path)
    assert not (tmp_path / "runs").exists()


# A kill at a chosen point of the file writes, from inside the child process: after the
# trace's temporary is half written, and between the trace and its record.
_KILL_HOOK = r"""
import os, signal, sys
import fara_gym.experiments.io as fio
import fara_app.reproduce as rep
where, target = sys.argv[1], sys.argv[2]
orig_atomic, orig_json = fio.atomic_write, rep.write_json
def atomic(path, write, binary=False):
    if where == "inside" and str(path).endswith(target):
        def half(f):
            import io
            buf = io.BytesIO(); write(buf); data = buf.getvalue()
            f.write(data[: len(data) // 2]); f.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        return orig_atomic(path, half, binary)
    return orig_atomic(path, write, binary)
def write_json(path, data):
    if where == "between" and str(path).endswith(target.replace(".npz", ".json")):
        os.kill(os.getpid(), signal.SIGKILL)
    return orig_json(path, data)
fio.atomic_write = atomic
rep.write_json = write_json
rep.reproduce(sys.argv[3], duration_s=2.0, experiments=("example2",), jobs=1, figures=False)
"""


@pytest.mark.slow  # measured 4.7 s (inside), 5.7 s (between) on the shared 2-core machine
@pytest.mark.parametrize("where", ["inside", "between"])
def test_kill_inside_a_trace_write_or_before_its_record_finishes_identically(
        where, clean_reproduction, tmp_path):
    src, first = clean_reproduction
    out = tmp_path / "rep"
    proc = subprocess.run([sys.executable, "-c", _KILL_HOOK, where, "A2.npz", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    runs = out / "runs"
    if where == "inside":  # the torn temporary is there, the trace is not
        assert list(runs.glob(".A2.npz.*.tmp")) and not (runs / "A2.npz").exists()
    else:  # the new trace is there, its record is not
        assert (runs / "A2.npz").exists() and not (runs / "A2.json").exists()
    done = subprocess.run([sys.executable, "-m", "fara_app", "reproduce", "--out", str(out),
                           "--duration", "2", "--jobs", "1", "--no-figures", "--experiments",
                           "example2"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert not list(runs.glob(".*.tmp"))
    again = json.loads((out / "results.json").read_text())
    assert again["example2"] == _without_wall(first["example2"], again["example2"])
    for name in ("A1", "A2", "A3", "A4"):
        a = json.loads((runs / f"{name}.json").read_text())
        b = json.loads((src / "runs" / f"{name}.json").read_text())
        assert a["trace"]["sha256"] == b["trace"]["sha256"]  # the same trace, byte for byte


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(x) for x in text.split()]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited; only its parent has not collected it


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_workers_exit_when_the_main_process_is_killed(tmp_path):
    cmd = [sys.executable, "-m", "fara_app", "reproduce", "--out", str(tmp_path / "rep"),
           "--duration", "30", "--jobs", "2", "--no-figures", "--experiments", "example2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        assert _wait_for(lambda: len(_children(proc.pid)) >= 2, 120), "the pool never started"
        workers = _children(proc.pid)
        time.sleep(0.5)  # the workers are simulating now
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        # The watchdog polls twice a second; 10 s leaves room for a loaded machine.
        gone = _wait_for(lambda: not any(_alive(w) for w in workers), 10)
        assert gone, f"workers {[w for w in workers if _alive(w)]} outlived their parent"
    finally:
        proc.kill()
        for w in workers:  # only the pids this test saw start
            if _alive(w):
                os.kill(w, signal.SIGKILL)


@pytest.mark.slow  # measured 14 s on the shared 2-core machine
def test_reproduction_killed_at_random_moments_finishes_with_the_same_numbers(
        clean_reproduction, tmp_path):
    # kill -9 at seeded random moments (start-up, simulation, trace and record writes all
    # take a share of the 2 s runs), several times, then let it finish.
    src, first = clean_reproduction
    out = tmp_path / "rep"
    cmd = [sys.executable, "-m", "fara_app", "reproduce", "--out", str(out), "--duration", "2",
           "--jobs", "2", "--no-figures", "--experiments", "example2"]
    # The kill moments are fractions of how long this command takes here, uninterrupted,
    # measured now (a fixed window in seconds missed every run on a quiet machine, and would
    # on a slow one kill only at start-up).
    start = time.monotonic()
    subprocess.run([*cmd[:5], str(tmp_path / "timing"), *cmd[6:]], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    whole = time.monotonic() - start
    # An attempt can run faster than the timing run (warm file caches, a quieter moment:
    # the reproduction got ~4x faster, and a draw late in the window then landed after
    # completion, killing nothing). Such a miss tests nothing, so it is not counted: the
    # folder is emptied and the window halved, and the draws go on until up to 4 kills
    # have landed while the command was running (checked with poll() just before).
    import shutil

    rng = np.random.default_rng(170)
    window, kills, misses = whole, 0, 0
    while kills < 4 and misses < 8:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(float(rng.uniform(0.1, 0.9)) * window)
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
            proc.wait(30)
            if (out / "results.json").exists():
                break
            continue
        proc.wait(30)
        if kills:  # it finished what an earlier kill interrupted: the resume under test
            break
        misses += 1
        shutil.rmtree(out, ignore_errors=True)
        window /= 2
    assert kills >= 1, f"every attempt finished before its kill ({misses} draws, window {window:.3f} s)"
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    again = json.loads((out / "results.json").read_text())
    assert again["example2"] == _without_wall(first["example2"], again["example2"])
    for name in ("A1", "A2", "A3", "A4"):
        a = json.loads((out / "runs" / f"{name}.json").read_text())
        b = json.loads((src / "runs" / f"{name}.json").read_text())
        assert a["trace"]["sha256"] == b["trace"]["sha256"]
    assert not list(out.rglob(".*.tmp"))


def test_a_reproduction_with_another_duration_in_the_same_folder_reruns_everything(
        clean_reproduction, tmp_path, capsys):
    import shutil

    src, _ = clean_reproduction
    out = tmp_path / "rep"
    shutil.copytree(src, out)
    capsys.readouterr()
    results = _reproduce_quiet(out, duration_s=2.5)
    err = capsys.readouterr().err
    assert err.count("has other settings") == 4, err
    data = json.loads((out / "results.json").read_text())
    assert data["config"]["duration_s"] == 2.5 and "(2.5 s episodes" in (out / "tables.md").read_text()
    for name in ("A1", "A2", "A3", "A4"):
        rec = json.loads((out / "runs" / f"{name}.json").read_text())
        assert rec["key"]["duration_s"] == 2.5
        with np.load(out / "runs" / f"{name}.npz") as tr:  # the trace is 2.5 s long too
            assert abs(float(tr["t"][-1]) - 2.5) < 0.011  # decimated by 10 steps of 1 ms
        assert results["example2"]["methods"][name]["simulated_s"] == 2.5
