"""``fara-gym bench`` / ``scripts/bench.py``: what one physics step with a controller costs.

Every figure is measured in this run, with warm-up and repeats (the median of
``repeats`` timings of ``n`` calls each, so a noisy neighbour on a shared machine moves a
single repeat, not the figure); ratios against the bare PyBullet floor measured in the same
run are the headline. Results are printed as a table and written to ``bench.json``, plus a
plot of per-environment controller cost against batch size.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections import deque
from itertools import repeat
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import pybullet as pb

import controllers
import fara_gym  # noqa: F401  (registers FaraAT2-v0)
from agents.envs import make_agent_env
from agents.vector_residual import ResidualVectorEnv
from controllers import AFxTSMC
from fara_app.reproduce import reproduce as run_reproduction
from fara_gym.env import FaraAT2Env
from fara_gym.experiments.io import atomic_write, write_json
from fara_gym.experiments.rollout import rollout
from fara_gym.model import RobotModel
from fara_gym.sim import BulletWorld, drain_idle
from fara_gym.vector_env import FaraAT2VectorEnv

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


WORLD_SIZES = (1, 16, 64, 256)


def _interleaved(fns: dict[str, Callable[[], Any]], n: int, repeats: int,
                 with_min: bool = False) -> dict[str, float]:
    """Median seconds per call of each of ``fns``, measured in turn within every repeat,
    so that their ratios see the same load of a shared machine; ``with_min``: also the
    least of the repeats (``<key>_min``), the block least disturbed by other processes."""
    for fn in fns.values():
        for _ in range(max(n // 10, 1)):
            fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for key, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            times[key].append((time.perf_counter() - t0) / n)
    out = {k: statistics.median(v) for k, v in times.items()}
    if with_min:
        out.update({f"{k}_min": min(v) for k, v in times.items()})
    return out


def _floor_step(world) -> Callable[[], None]:
    """Bare PyBullet for every arm of ``world``, in the call form ``BulletWorld.step``
    uses for its layout, without its array conversion: for a world held as one multibody
    one ``setJointMotorControlArray`` and one ``getJointStates`` per multibody of up to 31
    arms and one ``stepSimulation``; for one multibody per arm those two calls per arm (positional
    arguments, through map)."""
    c, joints, zeros = world.client, world.joints, (0.0, 0.0, 0.0)
    control, get, torque = pb.setJointMotorControlArray, pb.getJointStates, pb.TORQUE_CONTROL
    if world.combined is not None:
        lots = [(body, every, nothing) for body, every, nothing, _ in world.lots]

        def step_all():
            for body, every, nothing in lots:
                control(body, every, torque, nothing, nothing, nothing, nothing, nothing, c)
            pb.stepSimulation(c)
            for body, every, _ in lots:
                get(body, every, c)

        return step_all
    bodies = world.bodies

    def step():
        deque(map(control, bodies, repeat(joints), repeat(torque), repeat(zeros), repeat(zeros),
                  repeat(zeros), repeat(zeros), repeat(zeros), repeat(c)), 0)
        pb.stepSimulation(c)
        deque(map(get, bodies, repeat(joints), repeat(c)), 0)

    return step


def bench_floor(n: int, repeats: int) -> float:
    """Bare PyBullet, one arm in its own world: seconds per step."""
    world = BulletWorld(0.001, [None])
    try:
        return _time(_floor_step(world), n, repeats)
    finally:
        world.close()


def bench_worlds(n: int, repeats: int, sizes: tuple[int, ...] = WORLD_SIZES) -> dict[str, dict]:
    """Per world of N arms, seconds per step of all N arms: the bare PyBullet floor, the
    vector env (fixed gravity-compensating actions), the vector env + AFxTSMC batched over
    the N arms, all three measured in turn. At N = 64 also 64 separate one-arm worlds."""
    out: dict[str, dict] = {}
    for size in sizes:
        world = BulletWorld(0.001, [None] * size)
        venv = FaraAT2VectorEnv(num_envs=size, max_episode_steps=2000)
        venv.reset(seed=0)
        arm = venv.arms[0]
        action = np.tile(arm.model.gravity(arm.initial_position) / arm.torque_limit, (size, 1))
        loop_env = FaraAT2VectorEnv(num_envs=size, max_episode_steps=2000)
        policy = AFxTSMC.from_env(loop_env)
        state = {"obs": loop_env.reset(seed=0)[0]}
        going_on = np.zeros(size, dtype=bool)  # a reset shows as the time going back to 0

        def closed_loop():
            act, _ = policy.predict(state["obs"], episode_start=going_on)
            state["obs"] = loop_env.step(act)[0]

        # The layout of every earlier round, and of a world whose arms changed plant.
        per_body = BulletWorld(0.001, [None] * size, one_body_per_arm=True)
        fns = {"floor_s": _floor_step(world), "vector_s": lambda: venv.step(action),
               "vector_afxtsmc_s": closed_loop, "per_body_floor_s": _floor_step(per_body)}
        if size == 64:
            separate = [BulletWorld(0.001, [None]) for _ in range(size)]
            steps = [_floor_step(w) for w in separate]

            def separate_floor():
                for step in steps:
                    step()

            fns["separate_worlds_floor_s"] = separate_floor
        out[str(size)] = _interleaved(fns, max(2000 // size, 10), repeats)
        for env in (venv, loop_env):
            env.close()
        world.close()
        per_body.close()
        if size == 64:
            for w in separate:
                w.close()
    drain_idle()
    return out


def bench_env_step(n: int, repeats: int) -> float:
    env = FaraAT2Env(episode_length_s=None)
    env.reset(seed=0)
    try:
        return _time(_holding_step(env), n, repeats)
    finally:
        env.close()


def _holding_step(env) -> Callable[[], Any]:
    """One ``env.step`` per call under gravity compensation, which keeps the arm near its
    start, reset every 2000 calls, so any number of calls stays far from the bounds."""
    base = env.unwrapped
    action = base.model.gravity(base.initial_position) / base.torque_limit
    state = {"k": 0}

    def step():
        state["k"] += 1
        if state["k"] % 2000 == 0:
            env.reset(seed=0)
        env.step(action)

    return step


def bench_creation(repeats: int) -> dict[str, float]:
    """``gym.make("FaraAT2-v0")`` after the first in this process (made and closed, as
    Gymnasium's ``benchmark_init`` does), and building a 64-arm vector env."""
    gym.make("FaraAT2-v0").close()
    make = _time(lambda: gym.make("FaraAT2-v0").close(), 50, repeats)
    builds = []
    for _ in range(min(repeats, 3)):
        t0 = time.perf_counter()
        FaraAT2VectorEnv(num_envs=64).close()
        builds.append(time.perf_counter() - t0)
        drain_idle()  # a fresh build each time, not an idle world
    return {"make_s": make, "vector64_build_s": statistics.median(builds)}


def bench_single_vs_reacher(n: int, repeats: int) -> dict[str, float] | None:
    """``env.step`` of ``gym.make("FaraAT2-v0")`` and of Gymnasium's MuJoCo ``Reacher-v5``
    (the peer; both with gym.make's wrappers, fixed actions), measured in turn within each
    repeat, and gym.make of the peer after the first. None without gymnasium[mujoco]."""
    try:
        import mujoco  # noqa: F401

        reacher = gym.make("Reacher-v5")
    except Exception:  # noqa: BLE001 - any missing piece of the optional extra
        return None
    ours = gym.make("FaraAT2-v0")
    ours.reset(seed=0)
    reacher.reset(seed=0)
    step_ours = _holding_step(ours)
    a_peer = np.zeros(reacher.action_space.shape, dtype=reacher.action_space.dtype)

    try:  # (Reacher steps on past its 50-step limit: allowed, and the same cost)
        # Many short blocks in turn: on a shared machine the least disturbed block of each
        # (``_min``) is the steadier ratio; the medians are kept beside it.
        times = _interleaved({"env_step_s": step_ours, "reacher_step_s": lambda: reacher.step(a_peer)},
                             max(n // 10, 100), 10 * repeats, with_min=True)
    finally:
        ours.close()
        reacher.close()
    times["reacher_make_s"] = _time(lambda: gym.make("Reacher-v5").close(), 50, repeats)
    return times


def _observations(batch: int, seed: int = 0) -> np.ndarray:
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
    env = FaraAT2Env()
    results: dict[str, dict[str, float]] = {}
    # A1–A4, CT and Example 1's SMC with its three observers.
    for name, cls in {**controllers.METHODS, "SMC": controllers.ConventionalSMC}.items():
        results[name] = {}
        for batch in BATCHES:
            policy = cls.from_env(env)
            obs = _observations(batch)
            policy.predict(obs)  # allocates the batch's state
            calls = max(n // batch, 20)
            going_on = np.zeros(batch, dtype=bool)  # the flags a rollout or SB3 passes
            per_call = _time(lambda: policy.predict(obs, episode_start=going_on), calls, repeats)
            results[name][str(batch)] = per_call
    env.close()
    return results


def bench_model(n: int, repeats: int) -> dict[str, float]:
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


def bench_episode(repeats: int, duration_s: float = 30.0) -> tuple[float, float]:
    """Wall and CPU time [s] of one env + AFxTSMC episode through ``rollout`` with its
    recording (the reproduction's inner loop), medians. The CPU time (this process's) is
    what the episode costs whatever else the shared machine runs."""
    walls, cpus = [], []
    for _ in range(repeats):
        env = FaraAT2Env()
        policy = AFxTSMC.from_env(env)
        c0, t0 = time.process_time(), time.perf_counter()
        rollout(env, policy, duration_s)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        env.close()
    return statistics.median(walls), statistics.median(cpus)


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


def _batchable_config(n_envs: int = 1):
    """The shipped PPO residual block as ``fara-gym train`` reads it, with ``n_envs``: the
    single-env and the batched paths run the same design (every option of the block is
    batched, ``agents.vector_residual.UNBATCHED_OPTIONS`` is empty) and are timed like for like."""
    from agents.train import load_hyperparams

    cfg = load_hyperparams("ppo", "residual", overrides=[f"n_envs={n_envs}"])
    _, config, env_options = cfg.split_env_kwargs()
    return cfg, config, env_options


def bench_residual_wrapper(n: int, repeats: int, arms: int = 16) -> dict[str, float] | None:
    """Per agent step and arm: the residual composition of the shipped PPO design (10
    physics steps with AFxTSMC, decoupled residual hidden from the observer, and the
    block's other options) over one env (the agent's wrapper stack) and over ``arms`` arms of one world (``ResidualVectorEnv``)."""
    try:
        cfg, config, env_options = _batchable_config()  # reads the block with PyYAML
    except ImportError:
        return None
    single = make_agent_env("residual", scenario="paper", **{k: v for k, v in cfg.env_kwargs.items()
                                                              if k != "scenario"})
    single.reset(seed=0)
    batched = ResidualVectorEnv(FaraAT2VectorEnv(num_envs=arms, autoreset_mode="Disabled",
                                                 **env_options),
                                "residual", config, base_factory=AFxTSMC.from_env)
    batched.reset(seed=0)
    a1 = np.full(3, 0.1, dtype=np.float32)
    an = np.full((arms, 3), 0.1, dtype=np.float32)
    times = _interleaved({"single_s": lambda: single.step(a1),
                          "batched_s": lambda: batched.step(an)}, max(n // 50, 20), repeats)
    single.close()
    batched.close()
    return {"single_s_per_agent_step": times["single_s"], "arms": arms,
            "batched_s_per_agent_step_per_arm": times["batched_s"] / arms}


def bench_ppo_training(arms: int = 16, rollouts: int = 5, scenario: str = "paper") -> dict[str, float] | None:
    """Residual PPO agent steps per second of ``model.learn`` (rollouts and updates; the
    setup and a first rollout excluded; the median rollout of ``rollouts``, the two paths
    in turn), the shipped PPO block as ``fara-gym train`` uses it, for 1 env (SB3's
    DummyVecEnv of one wrapped env) against ``arms`` arms of one world, on ``scenario``
    (``"paper"``, the bar's; ``"suite:train"``, the block's own training distribution:
    a new episode per reset, two nominal models among the arms)."""
    try:
        import torch
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import VecNormalize

        from agents.train import build_vec_env, resolve_policy
    except ImportError:
        return None
    torch.set_num_threads(1)  # as agents.train does
    out: dict[str, Any] = {"arms": arms, "scenario": scenario}
    models, steps, times, cpu, updates = {}, {}, {}, {}, {}
    for label, n_envs in (("single", 1), ("batched", arms)):
        cfg, _, _ = _batchable_config(n_envs)
        venv = VecNormalize(build_vec_env(scenario, cfg, 0, n_envs), norm_obs=True,
                            norm_reward=False, clip_obs=10.0)
        models[label] = PPO(resolve_policy(cfg.policy), venv, seed=0, device="cpu", **cfg.algo_kwargs)
        steps[label] = cfg.algo_kwargs["n_steps"] * n_envs  # one rollout and its update
        models[label].learn(steps[label])  # the first: setup and warm-up, not timed
        times[label], cpu[label] = [], []
        _time_updates(models[label], updates.setdefault(label, []))
    # Rollout by rollout in turn, so that both paths see the same load of a shared machine.
    # The process's CPU time beside the wall time: other jobs on the cores inflate it far
    # less (the bar is the wall-clock ratio; the CPU-time one tells load from code).
    for _ in range(rollouts):
        for label, model in models.items():
            c0, t0 = time.process_time(), time.perf_counter()
            model.learn(steps[label], reset_num_timesteps=False)
            times[label].append(time.perf_counter() - t0)
            cpu[label].append(time.process_time() - c0)
    for label, model in models.items():
        out[f"{label}_steps_per_s"] = steps[label] / statistics.median(times[label])
        out[f"{label}_steps_per_cpu_s"] = steps[label] / statistics.median(cpu[label])
        # PPO's update (n_epochs over the rollout) costs the same per sample on both paths:
        # it bounds the ratio the batched rollouts can reach.
        out[f"{label}_update_s_per_step"] = statistics.median(updates[label]) / steps[label]
        model.get_env().close()
    return out


def _time_updates(model, into: list[float]) -> None:
    """Record the wall time of each of ``model``'s PPO updates (``train()``) in ``into``."""
    update = model.train

    def timed() -> None:
        t0 = time.perf_counter()
        update()
        into.append(time.perf_counter() - t0)

    model.train = timed


def bench_example2_batch(duration_s: float = 3.0) -> dict[str, float]:
    """Example 2 (A1–A4) for ``duration_s``: four single-env runs one after the other
    against the four controllers on four arms of one world (each controller's own
    ``predict`` per step, one vector-env step), in one process, with the rollout's
    recording. The reproduction's worker pool runs the single-env runs two at a time."""
    labels = ("A1", "A2", "A3", "A4")
    t0 = time.perf_counter()
    for label in labels:
        env = FaraAT2Env()
        rollout(env, controllers.METHODS[label].from_env(env), duration_s)
        env.close()
    singles = time.perf_counter() - t0
    venv = FaraAT2VectorEnv(num_envs=4)
    policies = [controllers.METHODS[label].from_env(venv) for label in labels]
    steps = int(round(duration_s / venv.dt))
    t0 = time.perf_counter()
    obs, _ = venv.reset(seed=0)
    start = np.ones(1, dtype=bool)
    actions = np.empty((4, 3))
    rec_q = np.empty((steps, 4, 3))
    rec_u = np.empty((steps, 4, 3))
    for k in range(steps):
        for i, policy in enumerate(policies):
            actions[i] = policy.predict(obs[i:i + 1], episode_start=start)[0][0]
        start = np.zeros(1, dtype=bool)
        obs, _, _, _, info = venv.step(actions)
        rec_q[k], rec_u[k] = obs[:, :3], info["applied_torque"]
    batch = time.perf_counter() - t0
    venv.close()
    return {"duration_s": duration_s, "singles_sequential_s": singles, "batch_s": batch}


def bench_reproduce() -> dict[str, float]:
    """The full reproduction (2 workers, figures) in this process: its wall time and the
    CPU time it used (this process and its workers), whose half is the wall time two
    free cores would need if nothing else ran."""
    with tempfile.TemporaryDirectory() as tmp:
        c0, t0 = _cpu(resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN), time.perf_counter()
        run_reproduction(tmp, figures=True)
        return {"wall_s": time.perf_counter() - t0,
                "cpu_s": _cpu(resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN) - c0}


def _cpu(*who: int) -> float:
    """User + system CPU seconds of ``who`` (``resource.RUSAGE_SELF``, ``RUSAGE_CHILDREN``:
    the finished child processes)."""
    return sum(r.ru_utime + r.ru_stime for r in map(resource.getrusage, who))


# What a newcomer's first run does, timed inside the fresh process: the imports,
# gym.make, then `steps` steps of the env with AFxTSMC (its first call compiles the kernels
# when the cache is empty). Printed as one JSON line.
COLD_START_CODE = """
import json, sys, time
steps = int(sys.argv[1])
t0 = time.perf_counter()
import gymnasium as gym
import fara_gym
import controllers
from fara_gym.kernels import backend
t1 = time.perf_counter()
env = gym.make("FaraAT2-v0")
obs, _ = env.reset(seed=0)
policy = controllers.AFxTSMC.from_env(env)
t2 = time.perf_counter()
for _ in range(steps):
    action, _ = policy.predict(obs)
    obs, reward, terminated, truncated, info = env.step(action)
t3 = time.perf_counter()
env.close()
print(json.dumps({"steps": steps, "import_s": t1 - t0, "make_s": t2 - t1, "steps_s": t3 - t2,
                  "backend": backend(), "cpu_s_in_process": time.process_time()}))
"""


def bench_cold_start(steps: int = 1000, env: dict[str, str] | None = None) -> dict[str, Any]:
    """A newcomer's first run: a fresh Python process with an empty kernel cache (numba's
    and fara-gym's cache folders both set to a new temporary folder) imports fara_gym,
    makes FaraAT2-v0 and steps it ``steps`` times with AFxTSMC. Its wall time from start
    to exit and its CPU time (user + system, interpreter start and compilation included),
    with the in-process split. ``env``: more environment variables for the process."""
    with tempfile.TemporaryDirectory(prefix="fara-gym-cold-") as cache:
        child_env = {**os.environ, "NUMBA_CACHE_DIR": cache, "FARA_GYM_CACHE_DIR": cache, **(env or {})}
        c0, t0 = _cpu(resource.RUSAGE_CHILDREN), time.perf_counter()
        done = subprocess.run([sys.executable, "-c", COLD_START_CODE, str(steps)], env=child_env,
                              capture_output=True, text=True, check=True)
        wall, cpu = time.perf_counter() - t0, _cpu(resource.RUSAGE_CHILDREN) - c0
    inside = json.loads(done.stdout.strip().splitlines()[-1])
    return {"wall_s": wall, "cpu_s": cpu, **inside}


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
    """Measure everything; print the table; write bench.json, bench_batch.png (controller
    cost per env against batch size) and bench_world.png (per-arm cost against N)."""
    n, repeats = (2000, 3) if quick else (5000, 5)
    load_at_start = os.getloadavg()[0]
    floor = bench_floor(n, repeats)
    results: dict[str, Any] = {"machine": dict(machine(), load_1min=[load_at_start]),
                               "repeats": repeats, "floor_s_per_step": floor}
    results["worlds"] = bench_worlds(n, repeats, WORLD_SIZES[:3] if quick else WORLD_SIZES)
    results["env_step_s"] = bench_env_step(n, repeats)
    results["vs_reacher"] = bench_single_vs_reacher(n, repeats)
    results["creation"] = bench_creation(repeats)
    results["controllers_s_per_call"] = bench_controllers(n, repeats)
    results["model_s_per_call"] = bench_model(n, repeats)
    duration = 5.0 if quick else 30.0
    wall, cpu = bench_episode(1 if quick else 3, duration_s=duration)
    results["episode_env_afxtsmc"] = {"duration_s": duration, "wall_s": wall, "cpu_s": cpu,
                                      "real_time_factor": duration / wall,
                                      "real_time_factor_cpu": duration / cpu}
    results["residual_sac_s_per_agent_step"] = bench_residual_sac(max(n // 20, 50), repeats)
    results["residual_wrapper"] = bench_residual_wrapper(n, repeats)
    results["ppo_residual_training"] = None if quick else bench_ppo_training()
    results["ppo_residual_training_suite"] = None if quick else bench_ppo_training(scenario="suite:train")
    results["example2_batch"] = bench_example2_batch(1.0 if quick else 3.0)
    results["reproduce"] = bench_reproduce() if reproduce else None
    results["cold_start"] = bench_cold_start()
    # The machine is shared: the load it carried, for reading the absolute numbers.
    results["machine"]["load_1min"].append(os.getloadavg()[0])
    out = Path(out)
    write_json(out / "bench.json", results)
    print(table(results))
    try:
        plot_batches(results, out / "bench_batch.png")
        plot_worlds(results, out / "bench_world.png")
    except ImportError:
        pass
    return results


def _us(s: float) -> str:
    return f"{s * 1e6:9.2f} µs"


def _row(label: str, s: float, ratio: float) -> str:
    return f"{label:<58}{_us(s)}{ratio:>10.2f}"


def table(r: dict) -> str:
    """The printed report of ``run``'s results, one line per measurement."""
    lines = [f"machine: {r['machine'].get('cpu', '?')}, {r['machine']['cpus']} cpus, "
             f"Python {r['machine']['python']}, numpy {r['machine']['numpy']}",
             f"{'what':<58}{'time':>13}{'ratio':>10}",
             _row("1. bare PyBullet step, one arm alone (floor)", r["floor_s_per_step"], 1.0)]
    for part in (_table_worlds, _table_single_env, _table_per_call, _table_rl, _table_runs):
        lines += part(r)
    lines.append("load average (1 min) at the start and the end of the run: "
                 + " / ".join(f"{x:.1f}" for x in r["machine"].get("load_1min", [])))
    return "\n".join(lines)


def _table_worlds(r: dict) -> list[str]:
    lines = []
    for size, w in r["worlds"].items():
        k = int(size)
        lines.append(_row(f"1. N={k} arms in one world: PyBullet floor, per arm", w["floor_s"] / k, 1.0))
        lines.append(_row("   vector env step, per arm (× that floor)", w["vector_s"] / k,
                          w["vector_s"] / w["floor_s"]))
        lines.append(_row("   vector env + AFxTSMC, per arm (× that floor)", w["vector_afxtsmc_s"] / k,
                          w["vector_afxtsmc_s"] / w["floor_s"]))
        if "per_body_floor_s" in w:
            lines.append(_row("   the floor with one multibody per arm, per arm (× one multibody)",
                              w["per_body_floor_s"] / k, w["per_body_floor_s"] / w["floor_s"]))
            lines.append(_row("   vector env step, per arm (× the per-body floor)", w["vector_s"] / k,
                              w["vector_s"] / w["per_body_floor_s"]))
        if "separate_worlds_floor_s" in w:
            lines.append(_row(f"   {k} separate one-arm worlds: floor per arm (× one world)",
                              w["separate_worlds_floor_s"] / k, w["separate_worlds_floor_s"] / w["floor_s"]))
    return lines


def _table_single_env(r: dict) -> list[str]:
    floor = r["floor_s_per_step"]
    lines = [_row("2. env.step, fixed action (× floor)", r["env_step_s"], r["env_step_s"] / floor)]
    if r.get("vs_reacher"):
        v = r["vs_reacher"]
        lines.append(_row("2. gym.make('FaraAT2-v0').step (in turn with the next)", v["env_step_s"], 1.0))
        lines.append(_row("2. gym.make('Reacher-v5').step (MuJoCo peer)", v["reacher_step_s"],
                          v["reacher_step_s"] / v["env_step_s"]))
        lines.append(f"   FaraAT2-v0 step / Reacher-v5 step = {v['env_step_s'] / v['reacher_step_s']:.2f} "
                     "(medians)" + (f", {v['env_step_s_min'] / v['reacher_step_s_min']:.2f} "
                                    "(least-disturbed blocks)" if "env_step_s_min" in v else ""))
    c = r["creation"]
    lines.append(f"2. gym.make after the first: FaraAT2-v0 {c['make_s'] * 1e3:.2f} ms"
                 + (f", Reacher-v5 {r['vs_reacher']['reacher_make_s'] * 1e3:.2f} ms" if r.get("vs_reacher") else "")
                 + f"; 64-arm vector env built in {c['vector64_build_s']:.3f} s")
    return lines


def _table_per_call(r: dict) -> list[str]:
    floor = r["floor_s_per_step"]
    lines = []
    for name, by_batch in r["controllers_s_per_call"].items():
        for b, s in by_batch.items():
            lines.append(_row(f"3. {name}.predict, batch {b}: per env", s / int(b), s / int(b) / floor))
    for b, s in r["model_s_per_call"].items():
        lines.append(_row(f"4. nominal model W, h + solve, batch {b}: per state", s / int(b), s / int(b) / floor))
    ep = r["episode_env_afxtsmc"]
    steps = ep["duration_s"] / 0.001
    lines.append(_row(f"5. env + AFxTSMC per step ({ep['duration_s']:g} s episode)", ep["wall_s"] / steps,
                      ep["wall_s"] / steps / floor))
    lines.append(f"   episode wall time {ep['wall_s']:.2f} s, real-time factor {ep['real_time_factor']:.1f}"
                 + (f"; CPU time {ep['cpu_s']:.2f} s, real-time factor on CPU time "
                    f"{ep['real_time_factor_cpu']:.1f}" if "cpu_s" in ep else ""))
    return lines


def _table_rl(r: dict) -> list[str]:
    lines = []
    if r["residual_sac_s_per_agent_step"] is not None:
        s = r["residual_sac_s_per_agent_step"]
        lines.append(_row("6. residual wrapper (10 steps) + SAC predict", s, s / r["floor_s_per_step"]))
    if r.get("residual_wrapper"):
        w = r["residual_wrapper"]
        lines.append(_row("6. residual composition, one env, per agent step", w["single_s_per_agent_step"], 1.0))
        lines.append(_row(f"6. ... {w['arms']} arms of one world, per agent step and arm",
                          w["batched_s_per_agent_step_per_arm"],
                          w["single_s_per_agent_step"] / w["batched_s_per_agent_step_per_arm"]))
    for key in ("ppo_residual_training", "ppo_residual_training_suite"):
        if not r.get(key):
            continue
        p = r[key]
        lines.append(f"6. residual PPO training on {p.get('scenario', 'paper')}: "
                     f"{p['single_steps_per_s']:.0f} agent steps/s with one env, "
                     f"{p['batched_steps_per_s']:.0f} with {p['arms']} batched arms "
                     f"({p['batched_steps_per_s'] / p['single_steps_per_s']:.2f}×"
                     + (f"; on CPU time {p['batched_steps_per_cpu_s'] / p['single_steps_per_cpu_s']:.2f}×"
                        if "single_steps_per_cpu_s" in p else "")
                     + f"); PPO's update alone "
                     f"{1e3 * p['single_update_s_per_step']:.2f} / {1e3 * p['batched_update_s_per_step']:.2f} ms "
                     f"per agent step")
    return lines


def _table_runs(r: dict) -> list[str]:
    e = r["example2_batch"]
    lines = [f"7. Example 2 ({e['duration_s']:g} s, A1–A4): four single-env runs in turn "
             f"{e['singles_sequential_s']:.2f} s, one 4-arm batch {e['batch_s']:.2f} s"]
    if r.get("reproduce") is not None:
        rep = r["reproduce"]
        lines.append(f"7. full fara-gym reproduce: {rep['wall_s']:.1f} s wall, {rep['cpu_s']:.1f} s CPU "
                     f"(parent and workers)")
    if r.get("cold_start") is not None:
        c = r["cold_start"]
        lines.append(f"8. cold start (fresh process, empty kernel cache: import, gym.make, {c['steps']} "
                     f"steps with AFxTSMC, {c['backend']}): {c['wall_s']:.1f} s wall, {c['cpu_s']:.1f} s CPU "
                     f"(import {c['import_s']:.1f} s, make {c['make_s']:.1f} s, steps {c['steps_s']:.1f} s)")
    return lines


def _axes():
    """One log-log panel (matplotlib imported here: the plot extra is optional)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(6.5, 4.2))


def _save(fig, ax, path: Path, xlabel: str, ylabel: str, title: str) -> None:
    import matplotlib.pyplot as plt

    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110), binary=True)
    plt.close(fig)


def plot_batches(r: dict, path: Path) -> None:
    fig, ax = _axes()
    for name, by_batch in r["controllers_s_per_call"].items():
        b = np.array([int(k) for k in by_batch])
        ax.loglog(b, np.array(list(by_batch.values())) / b * 1e6, "o-", label=name)
    b = np.array([int(k) for k in r["model_s_per_call"]])
    ax.loglog(b, np.array(list(r["model_s_per_call"].values())) / b * 1e6, "k--", label="model + solve")
    ax.axhline(r["floor_s_per_step"] * 1e6, color="grey", ls=":", label="PyBullet step (floor)")
    _save(fig, ax, path, "batch size (environments)", "cost per environment [µs]",
          "Controller cost per environment vs batch size")


def plot_worlds(r: dict, path: Path) -> None:
    """Per-arm cost of one step against the number of arms N in one world."""
    sizes = np.array([int(k) for k in r["worlds"]])
    fig, ax = _axes()
    for key, label, style in (("floor_s", "PyBullet floor (the world's calls + stepSimulation)", "k--o"),
                              ("per_body_floor_s", "PyBullet floor, one multibody per arm", "k:^"),
                              ("vector_s", "vector env step", "o-"),
                              ("vector_afxtsmc_s", "vector env + AFxTSMC", "s-")):
        if all(key in r["worlds"][str(k)] for k in sizes):  # a run from before a key existed
            ax.loglog(sizes, [r["worlds"][str(k)][key] / k * 1e6 for k in sizes], style, label=label)
    ax.axhline(r["env_step_s"] * 1e6, color="C3", ls=":", label="single env.step")
    if r.get("vs_reacher"):
        ax.axhline(r["vs_reacher"]["reacher_step_s"] * 1e6, color="C4", ls="-.", label="Reacher-v5 env.step")
    _save(fig, ax, path, "arms N in one PyBullet world", "cost per arm and step [µs]",
          "Per-arm cost of a step against N")
