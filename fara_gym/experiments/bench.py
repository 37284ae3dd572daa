"""``fara-gym bench`` / ``scripts/bench.py``: what one physics step with a controller costs.

Every figure is measured in this run, with warm-up and repeats (the median of
``repeats`` timings of ``n`` calls each, so a noisy neighbour on a shared machine moves a
single repeat, not the figure); ratios against the bare PyBullet floor measured in the same
run are the headline. Results are printed as a table and written to ``bench.json``, plus a
plot of per-environment controller cost against batch size.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from fara_gym.experiments.io import atomic_write, write_json

BATCHES = (1, 8, 64, 256)


def _time(fn: Callable[[], Any], n: int, repeats: int, warmup: int = 1) -> float:
    """Median seconds per call of ``fn`` over ``repeats`` runs of ``n`` calls."""
    for _ in range(warmup):
        for _ in range(max(n // 10, 1)):
            fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t0) / n)
    return statistics.median(times)


def bench_floor(n: int, repeats: int) -> float:
    """Bare PyBullet: setJointMotorControlArray + stepSimulation + getJointStates."""
    import pybullet as pb

    from fara_gym.sim import BulletArm

    arm = BulletArm(0.001)
    c, body, joints, zeros = arm.client, arm.body, arm.joints, [0.0, 0.0, 0.0]

    def step():
        pb.setJointMotorControlArray(body, joints, pb.TORQUE_CONTROL, forces=zeros, physicsClientId=c)
        pb.stepSimulation(physicsClientId=c)
        pb.getJointStates(body, joints, physicsClientId=c)

    try:
        return _time(step, n, repeats)
    finally:
        arm.close()


def bench_env_step(n: int, repeats: int) -> float:
    from fara_gym.env import FaraAT2Env

    env = FaraAT2Env(episode_length_s=None)
    env.reset(seed=0)
    action = np.zeros(3)
    # Gravity compensation keeps the arm near its start, so n steps stay far from the bounds.
    action[:] = env.model.gravity(env.initial_position) / env.torque_limit
    state = {"k": 0}

    def step():
        state["k"] += 1
        if state["k"] % 2000 == 0:
            env.reset(seed=0)
        env.step(action)

    try:
        return _time(step, n, repeats)
    finally:
        env.close()


def _observations(batch: int, seed: int = 0) -> np.ndarray:
    from fara_gym.env import FaraAT2Env

    env = FaraAT2Env()
    obs, _ = env.reset(seed=seed)
    env.close()
    rng = np.random.default_rng(seed)
    out = np.repeat(obs[None], batch, axis=0)
    out[:, :6] += rng.normal(0, 0.01, size=(batch, 6))
    # Mid-episode: a controller restarts a slot's episode whenever its time is 0 (the
    # reset observation's), so repeated calls at t = 0 would time the restart path.
    out[:, -1] = 0.5
    return out


def bench_controllers(n: int, repeats: int) -> dict[str, dict[str, float]]:
    import controllers
    from fara_gym.env import FaraAT2Env

    env = FaraAT2Env()
    results: dict[str, dict[str, float]] = {}
    for name, cls in controllers.METHODS.items():
        results[name] = {}
        for batch in BATCHES:
            policy = cls.from_env(env)
            obs = _observations(batch)
            policy.predict(obs)  # allocates the batch's state
            calls = max(n // batch, 20)
            per_call = _time(lambda: policy.predict(obs), calls, repeats)
            results[name][str(batch)] = per_call
    env.close()
    return results


def bench_model(n: int, repeats: int) -> dict[str, float]:
    from fara_gym.model import RobotModel

    model = RobotModel().scaled(0.85)
    out = {}
    rng = np.random.default_rng(0)
    for batch in BATCHES:
        q = rng.uniform(-1, 1, size=(batch, 3))
        qd = rng.uniform(-1, 1, size=(batch, 3))
        tau = rng.uniform(-10, 10, size=(batch, 3))

        def call():
            w, h = model.dynamics(q, qd)
            np.linalg.solve(w, (tau - h)[..., None])

        out[str(batch)] = _time(call, max(n // batch, 20), repeats)
    return out


def bench_episode(repeats: int, duration_s: float = 30.0) -> float:
    """Wall time [s] of one env + AFxTSMC episode (the reproduction's inner loop)."""
    from controllers import AFxTSMC
    from fara_gym.env import FaraAT2Env
    from fara_gym.experiments.rollout import rollout

    times = []
    for _ in range(repeats):
        env = FaraAT2Env()
        policy = AFxTSMC.from_env(env)
        t0 = time.perf_counter()
        rollout(env, policy, duration_s)
        times.append(time.perf_counter() - t0)
        env.close()
    return statistics.median(times)


def bench_residual_sac(n: int, repeats: int) -> float | None:
    """Per agent step: ControllerActionWrapper (10 physics steps with AFxTSMC) + SAC predict."""
    try:
        from stable_baselines3 import SAC

        from agents.train import make_env
    except ImportError:
        return None
    import torch

    torch.set_num_threads(1)
    env = make_env("paper", "residual", {"action_repeat": 10})
    model = SAC("MlpPolicy", env, policy_kwargs={"net_arch": [64, 64]}, seed=0, device="cpu")
    obs, _ = env.reset(seed=0)
    state = {"obs": obs, "k": 0}

    def step():
        action, _ = model.predict(state["obs"], deterministic=True)
        state["obs"], _, term, trunc, _ = env.step(action)
        state["k"] += 1
        if term or trunc or state["k"] % 500 == 0:
            state["obs"], _ = env.reset(seed=0)

    try:
        return _time(step, n, repeats)
    finally:
        env.close()


def bench_reproduce() -> float:
    import tempfile

    from fara_gym.experiments.reproduce import reproduce

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        reproduce(tmp, figures=True)
        return time.perf_counter() - t0


def machine() -> dict[str, Any]:
    info = {"platform": platform.platform(), "python": platform.python_version(),
            "cpus": os.cpu_count(), "numpy": np.__version__}
    try:
        with open("/proc/cpuinfo") as f:
            info["cpu"] = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "?")
    except OSError:
        pass
    return info


def run(out: str | Path = "bench", quick: bool = False, reproduce: bool = True) -> dict:
    """Measure everything; print the table; write bench.json and bench_batch.png."""
    n, repeats = (2000, 3) if quick else (5000, 5)
    floor = bench_floor(n, repeats)
    results: dict[str, Any] = {"machine": machine(), "repeats": repeats,
                               "floor_s_per_step": floor}
    results["env_step_s"] = bench_env_step(n, repeats)
    results["controllers_s_per_call"] = bench_controllers(n, repeats)
    results["model_s_per_call"] = bench_model(n, repeats)
    episode = bench_episode(1 if quick else 3, duration_s=5.0 if quick else 30.0)
    results["episode_env_afxtsmc"] = {"duration_s": 5.0 if quick else 30.0, "wall_s": episode,
                                      "real_time_factor": (5.0 if quick else 30.0) / episode}
    results["residual_sac_s_per_agent_step"] = bench_residual_sac(max(n // 20, 50), repeats)
    results["reproduce_wall_s"] = bench_reproduce() if reproduce else None
    out = Path(out)
    write_json(out / "bench.json", results)
    print(table(results))
    try:
        plot_batches(results, out / "bench_batch.png")
    except ImportError:
        pass
    return results


def table(r: dict) -> str:
    floor = r["floor_s_per_step"]
    us = lambda s: f"{s * 1e6:9.2f} µs"  # noqa: E731
    lines = [f"machine: {r['machine'].get('cpu', '?')}, {r['machine']['cpus']} cpus, "
             f"Python {r['machine']['python']}, numpy {r['machine']['numpy']}",
             f"{'what':<52}{'time':>13}{'× floor':>10}",
             f"{'1. bare PyBullet step (floor)':<52}{us(floor)}{1.0:>10.2f}",
             f"{'2. env.step, fixed action':<52}{us(r['env_step_s'])}{r['env_step_s'] / floor:>10.2f}"]
    for name, by_batch in r["controllers_s_per_call"].items():
        for b, s in by_batch.items():
            lines.append(f"{f'3. {name}.predict, batch {b}: per env':<52}{us(s / int(b))}{s / int(b) / floor:>10.2f}")
    for b, s in r["model_s_per_call"].items():
        lines.append(f"{f'4. nominal model W, h + solve, batch {b}: per state':<52}{us(s / int(b))}{s / int(b) / floor:>10.2f}")
    ep = r["episode_env_afxtsmc"]
    steps = ep["duration_s"] / 0.001
    label = f"5. env + AFxTSMC per step ({ep['duration_s']:g} s episode)"
    lines.append(f"{label:<52}{us(ep['wall_s'] / steps)}{ep['wall_s'] / steps / floor:>10.2f}")
    lines.append(f"   episode wall time {ep['wall_s']:.2f} s, real-time factor {ep['real_time_factor']:.1f}")
    if r["residual_sac_s_per_agent_step"] is not None:
        s = r["residual_sac_s_per_agent_step"]
        lines.append(f"{'6. residual wrapper (10 steps) + SAC predict':<52}{us(s)}{s / floor:>10.2f}")
    if r["reproduce_wall_s"] is not None:
        lines.append(f"7. full fara-gym reproduce: {r['reproduce_wall_s']:.1f} s wall")
    return "\n".join(lines)


def plot_batches(r: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for name, by_batch in r["controllers_s_per_call"].items():
        b = np.array([int(k) for k in by_batch])
        ax.loglog(b, np.array(list(by_batch.values())) / b * 1e6, "o-", label=name)
    b = np.array([int(k) for k in r["model_s_per_call"]])
    ax.loglog(b, np.array(list(r["model_s_per_call"].values())) / b * 1e6, "k--", label="model + solve")
    ax.axhline(r["floor_s_per_step"] * 1e6, color="grey", ls=":", label="PyBullet step (floor)")
    ax.set_xlabel("batch size (environments)")
    ax.set_ylabel("cost per environment [µs]")
    ax.set_title("Controller cost per environment vs batch size")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110), binary=True)
    plt.close(fig)
