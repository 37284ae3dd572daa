"""``fara-gym reproduce``: the paper's Examples 1 and 2 on this plant, tables and figures.

Each run (one controller, one 30 s episode of the paper's setup) is independent: runs go
to a pool of worker processes, and each writes ``runs/<name>.json`` (metrics) and
``runs/<name>.npz`` (decimated traces for the figures) atomically when it completes. A
restarted reproduction reuses every finished run whose settings match, so an
interrupted one loses nothing already finished. ``results.json``, ``tables.md`` and
the figures are then assembled from those files.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from fara_gym.experiments.io import atomic_write, write_json, write_text
from fara_gym.experiments.metrics import observer_metrics, tracking_metrics
from fara_gym.experiments.rollout import decimate, rollout
from fara_gym.plants import DEFAULT_PLANT, get_plant

OBSERVERS = ("observer1", "observer2", "observer3")
METHOD_NAMES = ("A1", "A2", "A3", "A4")
# name -> (method, preset); presets are named constructors of the method's config.
RUNS: dict[str, tuple[str, str | None]] = {
    "example1": ("SMC", None),
    "A1": ("A1", None), "A2": ("A2", None), "A3": ("A3", None), "A4": ("A4", None),
    "A3_paper": ("A3", "paper"),
    "A4_fast_observer": ("A4", "fast_observer"),
}
EXPERIMENTS = {
    "example1": ("example1",),
    "example2": METHOD_NAMES,
    "variants": ("A3_paper", "A4_fast_observer"),
}
# Relative wall time of a run (measured with the numba backend): Example 1 runs three numpy
# observers, A1–A3 are numpy controllers, A4 is one compiled kernel, A3_paper diverges
# after 7 s of 30. Longest first lets two workers finish together.
COST = {"example1": 2.4, "A3": 1.5, "A1": 1.35, "A2": 1.3, "A4": 1.0, "A4_fast_observer": 0.85,
        "A3_paper": 0.5}
SETTLING_BAND = 0.5  # rad/s²: |D̂ − D| band for the observers' settling time (see docs)
PLOT_EVERY = 10  # keep every 10th sample (10 ms) in the saved traces
SCHEMA = 1


def _policy(name: str, env: Any):
    import controllers

    method, preset = RUNS[name]
    if method == "SMC":
        return controllers.ConventionalSMC.from_env(env, observers=OBSERVERS)
    cls = controllers.METHODS[method]
    if preset is None:
        return cls.from_env(env)
    config_cls = {"A3": controllers.ATDCConfig, "A4": controllers.AFxTSMCConfig}[method]
    return cls.from_env(env, config=getattr(config_cls, preset)())


def _config_record(policy: Any) -> dict:
    cfg = getattr(policy, "config", None)
    return {k: (asdict(v) if hasattr(v, "__dataclass_fields__") else v)
            for k, v in (asdict(cfg).items() if cfg is not None else [])}


def run_key(name: str, duration_s: float, seed: int, plant: str = DEFAULT_PLANT) -> dict:
    """What a finished run must match to be reused."""
    from fara_gym import __version__

    return {"schema": SCHEMA, "name": name, "duration_s": duration_s, "seed": seed,
            "version": __version__, "settling_band": SETTLING_BAND, "plant": plant}


def run_one(name: str, duration_s: float, seed: int, out_dir: str,
            plant: str = DEFAULT_PLANT) -> dict:
    """Simulate one run, write its files, return its record (also in runs/<name>.json)."""
    from fara_gym.env import FaraAT2Env

    env = FaraAT2Env(plant=plant)
    try:
        policy = _policy(name, env)
        internals = (tuple(f"d_hat_{o}" for o in OBSERVERS) if name == "example1"
                     else ("s", "gain") if RUNS[name][0] in ("A3", "A4") else ("s",))
        start = time.perf_counter()
        trace = rollout(env, policy, duration_s, seed=seed, internals=internals)
        wall = time.perf_counter() - start
        trace["tool"] = env.model.tool_position(trace["q"])
        trace["tool_ref"] = env.model.tool_position(trace["q_ref"])
    finally:
        env.close()
    record = {"key": run_key(name, duration_s, seed, plant), "wall_time_s": wall,
              "terminated": trace["terminated"], "termination_reason": trace["reason"],
              "simulated_s": trace["steps"] * env.dt, "config": _config_record(policy)}
    if name == "example1":
        # The estimate made at step k describes D during step k−1 (controllers.observers).
        t = trace["t"][:-2]
        d = trace["d"][:-1]
        record["observers"] = {o: observer_metrics(t, trace[f"d_hat_{o}"][1:], d, SETTLING_BAND)
                               for o in OBSERVERS}
        record["tracking"] = tracking_metrics(trace["t"], trace["e"], trace["u"])
    else:
        record["metrics"] = tracking_metrics(trace["t"], trace["e"], trace["u"])
    runs = Path(out_dir) / "runs"
    small = decimate({k: v for k, v in trace.items() if isinstance(v, np.ndarray)}, PLOT_EVERY)
    atomic_write(runs / f"{name}.npz", lambda f: np.savez_compressed(f, **small), binary=True)
    write_json(runs / f"{name}.json", record)  # last: its presence marks the run finished
    return record


def load_finished(name: str, duration_s: float, seed: int, out_dir: Path,
                  plant: str = DEFAULT_PLANT) -> dict | None:
    path = out_dir / "runs" / f"{name}.json"
    if not (path.is_file() and (out_dir / "runs" / f"{name}.npz").is_file()):
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return record if record.get("key") == run_key(name, duration_s, seed, plant) else None


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("fara-gym", "numpy", "gymnasium", "pybullet", "matplotlib"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _progress(total: int):
    try:
        from tqdm.auto import tqdm

        return tqdm(total=total, desc="reproduce", unit="run")
    except ImportError:  # the core install has no tqdm: print a line per run instead
        class _Plain:
            n = 0

            def update(self, k=1):
                self.n += k
                print(f"reproduce: {self.n}/{total} runs done", flush=True)

            def set_postfix_str(self, s):
                pass

            def close(self):
                pass

        return _Plain()


def reproduce(out_dir: str | Path = "results", duration_s: float = 30.0,
              experiments: tuple[str, ...] = ("example1", "example2", "variants"),
              seed: int = 0, jobs: int | None = None, force: bool = False,
              figures: bool = True, plant: str = DEFAULT_PLANT) -> dict:
    """Run the experiments, write results.json, tables.md and figures; return the results.

    ``plant``: a name of ``fara_gym.plants.PLANTS``, recorded in every run and results.json."""
    plant = get_plant(plant).name  # refuse a bad name before any work
    out = Path(out_dir)
    names = [n for e in experiments for n in EXPERIMENTS[e]]
    records: dict[str, dict] = {}
    if not force:
        for n in names:
            if (rec := load_finished(n, duration_s, seed, out, plant)) is not None:
                records[n] = rec
    # Longest runs first, so that the pool's two workers finish together.
    todo = sorted((n for n in names if n not in records), key=lambda n: -COST.get(n, 1.0))
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo) or 1))
    bar = _progress(len(names))
    bar.update(len(records))
    start = time.perf_counter()
    if todo and jobs == 1:
        for n in todo:
            records[n] = run_one(n, duration_s, seed, str(out), plant)
            bar.set_postfix_str(n)
            bar.update()
    elif todo:
        method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
        with ProcessPoolExecutor(jobs, mp_context=mp.get_context(method)) as pool:
            futures = {pool.submit(run_one, n, duration_s, seed, str(out), plant): n for n in todo}
            for fut in as_completed(futures):
                records[futures[fut]] = fut.result()
                bar.set_postfix_str(futures[fut])
                bar.update()
    bar.close()
    results = assemble(records, duration_s, seed, time.perf_counter() - start, plant)
    write_json(out / "results.json", results)
    from fara_gym.experiments.report import tables_markdown

    write_text(out / "tables.md", tables_markdown(results))
    if figures:
        try:
            from fara_gym.experiments.figures import draw_all
        except ImportError as exc:
            print(f"figures skipped ({exc}); install the 'repro' extra for them")
        else:
            results["figures"] = draw_all(out, names)
            write_json(out / "results.json", results)
    return results


def assemble(records: dict[str, dict], duration_s: float, seed: int, wall: float,
             plant: str = DEFAULT_PLANT) -> dict:
    """The results.json document from the per-run records."""
    results: dict[str, Any] = {
        "config": {"duration_s": duration_s, "seed": seed, "dt": 0.001,
                   "settling_band_rad_s2": SETTLING_BAND, "plant": plant,
                   "env": f"FaraAT2-v0 defaults (the paper's setup) with plant={plant!r}"},
        "versions": _versions(),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "wall_time_s": wall,
    }
    if "example1" in records:
        r = records["example1"]
        results["example1"] = {"observers": r["observers"], "smc_tracking": r["tracking"],
                               "config": r["config"]}
    methods = {n: _method_entry(records[n]) for n in METHOD_NAMES if n in records}
    if methods:
        results["example2"] = {"methods": methods}
    variants = {n: _method_entry(records[n]) for n in EXPERIMENTS["variants"] if n in records}
    if variants:
        results["variants"] = variants
    return results


def _method_entry(record: dict) -> dict:
    entry = dict(record["metrics"])
    entry.update(terminated=record["terminated"], termination_reason=record["termination_reason"],
                 simulated_s=record["simulated_s"], wall_time_s=record["wall_time_s"],
                 config=record["config"])
    return entry
