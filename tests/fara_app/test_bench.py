"""The benchmark's optional peer and its report (the timings themselves are not tested)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from fara_app import bench


def test_the_peer_is_skipped_cleanly_without_mujoco(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco -> ImportError
    assert bench.bench_single_vs_reacher(10, 1) is None


def _results(peer: bool) -> dict:
    world = {"floor_s": 64e-6, "vector_s": 80e-6, "vector_afxtsmc_s": 100e-6}
    return {
        "machine": {"cpu": "x", "cpus": 2, "python": "3.11", "numpy": "2", "load_1min": [3.25, 4.5]},
        "repeats": 1, "floor_s_per_step": 5e-6,
        "worlds": {"1": dict(world), "64": dict(world, separate_worlds_floor_s=128e-6)},
        "env_step_s": 20e-6,
        "vs_reacher": {"env_step_s": 22e-6, "reacher_step_s": 44e-6, "reacher_make_s": 2e-3}
        if peer else None,
        "creation": {"make_s": 5e-4, "vector64_build_s": 0.2},
        "controllers_s_per_call": {"A4": {"1": 1e-5, "64": 6.4e-5}},
        "model_s_per_call": {"1": 1e-5},
        "episode_env_afxtsmc": {"duration_s": 30.0, "wall_s": 1.0, "real_time_factor": 30.0,
                                "cpu_s": 0.75, "real_time_factor_cpu": 40.0},
        "residual_sac_s_per_agent_step": None, "residual_wrapper": None,
        "ppo_residual_training": {"arms": 16, "single_steps_per_s": 300.0, "batched_steps_per_s": 1500.0,
                                  "single_update_s_per_step": 2e-4, "batched_update_s_per_step": 2e-4,
                                  "single_steps_per_cpu_s": 400.0, "batched_steps_per_cpu_s": 1800.0}
        if peer else None,
        "ppo_residual_training_suite": {"arms": 16, "scenario": "suite:train", "single_steps_per_s": 250.0,
                                        "batched_steps_per_s": 1000.0, "single_update_s_per_step": 2e-4,
                                        "batched_update_s_per_step": 2e-4}
        if peer else None,
        "example2_batch": {"duration_s": 3.0, "singles_sequential_s": 2.0, "batch_s": 2.1},
        "reproduce": {"wall_s": 9.5, "cpu_s": 14.25} if peer else None,
    }


def test_the_table_reports_ratios_with_and_without_the_peer(tmp_path):
    with_peer = bench.table(_results(True))
    assert "Reacher-v5" in with_peer and "= 0.50" in with_peer
    assert "N=64 arms in one world" in with_peer and "1.25" in with_peer  # 80/64 µs
    assert "(5.00×; on CPU time 4.50×)" in with_peer and "0.20 / 0.20 ms" in with_peer  # PPO: 1500/300, 1800/400
    assert "on suite:train: 250 agent steps/s" in with_peer and "(4.00×)" in with_peer  # 1000/250
    assert "real-time factor on CPU time 40.0" in with_peer
    assert "9.5 s wall, 14.2 s CPU" in with_peer and "3.2 / 4.5" in with_peer  # reproduce, load
    without = bench.table(_results(False))
    assert "Reacher" not in without and "N=64" in without
    pytest.importorskip("matplotlib")  # the figure needs the plot extra; the table above does not
    bench.plot_worlds(_results(False), tmp_path / "w.png")
    assert (tmp_path / "w.png").stat().st_size > 1000


def test_the_rl_measurements_run_on_the_shipped_configuration():
    # They read agents/hyperparams and the agents' API: a change there must not leave
    # `fara-gym bench` broken behind a green suite (it once indexed the old dict block).
    pytest.importorskip("stable_baselines3")
    wrapper = bench.bench_residual_wrapper(60, 1, arms=2)
    assert wrapper["arms"] == 2 and wrapper["single_s_per_agent_step"] > 0
    assert wrapper["batched_s_per_agent_step_per_arm"] > 0
    for scenario in ("paper", "suite:train"):  # the bar's scenario and the block's own
        ppo = bench.bench_ppo_training(arms=2, rollouts=1, scenario=scenario)
        assert ppo["scenario"] == scenario
        assert ppo["single_steps_per_s"] > 0 and ppo["batched_steps_per_s"] > 0
        assert ppo["single_steps_per_cpu_s"] > 0 and ppo["batched_steps_per_cpu_s"] > 0


@pytest.mark.parametrize("extra", [("yaml",), ("yaml", "torch", "stable_baselines3", "tensorboard", "rich", "tqdm")])
def test_the_rl_measurements_are_skipped_cleanly_without_the_rl_extra(monkeypatch, extra):
    # A core install's `fara-gym bench`: the RL rows are None, as the MuJoCo peer's, not
    # a ModuleNotFoundError after minutes of measuring that throws every result away
    # (the residual composition read its configuration with PyYAML outside its guard).
    for name in extra:
        monkeypatch.setitem(sys.modules, name, None)  # import name -> ImportError
    for name in [m for m in sys.modules if m == "agents.train" or m.startswith("agents.train.")]:
        monkeypatch.delitem(sys.modules, name)  # imported afresh, as on that install
    assert bench.bench_residual_wrapper(60, 1, arms=2) is None
    assert bench.bench_ppo_training(arms=2, rollouts=1) is None
    assert bench.bench_residual_sac(10, 1) is None


def test_the_cold_start_runs_a_fresh_process_on_an_empty_cache(tmp_path):
    # The structure only (few steps, uncompiled: no compilation to wait for); the timing
    # itself is the benchmark's. The folder the child saw as both caches is new and empty
    # at its start: the cold start never reads this machine's compiled kernels.
    seen = tmp_path / "seen.txt"
    code = bench.COLD_START_CODE
    assert "steps = int(sys.argv[1])" in code and "AFxTSMC" in code and 'gym.make("FaraAT2-v0")' in code
    cold = bench.bench_cold_start(steps=3, env={"FARA_GYM_BACKEND": "numpy"})
    assert set(cold) == {"wall_s", "cpu_s", "steps", "import_s", "make_s", "steps_s", "backend",
                         "cpu_s_in_process"}
    assert cold["steps"] == 3 and cold["backend"] == "numpy"
    assert all(cold[k] >= 0 for k in ("wall_s", "cpu_s", "import_s", "make_s", "steps_s"))
    assert bench.run.__code__.co_names.count("bench_cold_start") == 1  # a row of every run
    probe = ("import os; empty = sorted(os.listdir(os.environ['NUMBA_CACHE_DIR']))\n"
             "from fara_gym.cache import numba_cache_dir\n"
             f"open({str(seen)!r}, 'w').write(f\"{{os.environ['NUMBA_CACHE_DIR']}}\\n"
             "{numba_cache_dir()}\\n{empty}\")")
    monkey_code = probe + "\n" + code
    original = bench.COLD_START_CODE
    try:
        bench.COLD_START_CODE = monkey_code
        bench.bench_cold_start(steps=1, env={"FARA_GYM_BACKEND": "numpy"})
    finally:
        bench.COLD_START_CODE = original
    folder, kernels, listing = seen.read_text().splitlines()
    assert kernels == str(Path(folder) / "numba") and listing == "[]"
    assert not Path(folder).exists()  # removed after the run


def test_the_table_reports_the_cold_start():
    r = _results(False)
    r["cold_start"] = {"steps": 1000, "backend": "numba", "wall_s": 12.25, "cpu_s": 10.5,
                       "import_s": 1.0, "make_s": 0.25, "steps_s": 9.5, "cpu_s_in_process": 10.0}
    line = bench.table(r).splitlines()[-2]
    assert line.startswith("8. cold start") and "1000 steps with AFxTSMC, numba" in line
    assert "12.2 s wall, 10.5 s CPU" in line
