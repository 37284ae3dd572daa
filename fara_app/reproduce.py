"""``fara-gym reproduce``: the paper's Examples 1 and 2 on this plant, tables and figures.

Each run (one controller, one 30 s episode of the paper's setup) is independent: runs go
to a pool of worker processes (which exit when the main process dies), and each writes
``runs/<name>.npz`` (decimated traces for the figures) and then ``runs/<name>.json``
(metrics, settings, the SHA-256 of the trace file and of the record itself), both
atomically. A restarted reproduction reuses a finished run only if it verifies: the
record parses, has every field, its own hash matches (a changed number is caught), its
settings match this reproduction's, and the trace's hash matches the record. Anything
else is rerun with a note on stderr, never reused and never a crash. ``tables.md``, the
figures and, last, ``results.json`` are then assembled from exactly those verified runs
(the traces the figures draw are the bytes whose hash the records hold), and
``results.json`` and ``tables.md`` carry the same ``runs_digest``.
"""

from __future__ import annotations

import io
import json
import multiprocessing as mp
import os
import platform
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import controllers
from fara_app.figures import FIGURE_FILES, draw_one, figure_runs
from fara_app.report import tables_markdown
from fara_gym import __version__
from fara_gym.env import FaraAT2Env
from fara_gym.experiments.io import (json_digest, remove_stale_temporaries, sha256, staged,
                                     write_bytes, write_json, write_text, writing)
from fara_gym.experiments.metrics import observer_metrics, tracking_metrics
from fara_gym.experiments.rollout import decimate, rollout
from fara_gym.kernels import backend
from fara_gym.plants import DEFAULT_PLANT, PLANTS
from fara_gym.validation import (ValidationError, check_int, check_number, check_output_dir,
                                 check_seed, check_unique)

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
SCHEMA = 3  # 2: records hold the trace's hash and their own; 3: that hash omits wall time
# --duration bounds: the steady-state window of Table 2 starts at 1.5 s, and 0.5 s of it
# is the least over which its RMSE means something; 300 s keeps a run's full-rate trace
# (~240 B per step) below 100 MB in each worker.
MIN_DURATION_S = 2.0
MAX_DURATION_S = 300.0
MAX_JOBS = 64
RECORD_FIELDS = ("key", "wall_time_s", "terminated", "termination_reason", "simulated_s",
                 "config", "trace", "record_sha256")


def _policy(name: str, env: Any):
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
    """What a finished run must match to be reused (the plant reading included)."""
    return {"schema": SCHEMA, "name": name, "duration_s": duration_s, "seed": seed,
            "version": __version__, "settling_band": SETTLING_BAND, "plant": plant}


def run_one(name: str, duration_s: float, seed: int, out_dir: str,
            plant: str = DEFAULT_PLANT) -> dict:
    """Simulate one run, write its files, return its record (also in runs/<name>.json)."""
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
    buf = io.BytesIO()
    np.savez_compressed(buf, **small)
    data = buf.getvalue()
    record["trace"] = {"file": f"{name}.npz", "sha256": sha256(data), "bytes": len(data)}
    record["record_sha256"] = record_digest(record)
    _clear(runs / f"{name}.npz")
    write_bytes(runs / f"{name}.npz", data)
    _clear(runs / f"{name}.json")
    write_json(runs / f"{name}.json", record)  # last: its presence marks the run finished
    return record


def record_digest(record: dict) -> str:
    """SHA-256 of a run record's content but its wall time (and its own hash): two runs
    with the same numbers have the same digest, and so do results.json and tables.md."""
    return json_digest({k: v for k, v in record.items() if k not in ("record_sha256", "wall_time_s")})


def _clear(path: Path) -> None:
    """Move a directory squatting on an output name aside (``<name>.bad``), so the
    atomic rename can put the file there; its content is kept, not deleted."""
    if path.is_dir() and not path.is_symlink():
        k = 0
        while (bad := path.with_name(f"{path.name}.bad{k or ''}")).exists():
            k += 1
        os.rename(path, bad)


def verify_run(name: str, duration_s: float, seed: int, out_dir: Path,
               plant: str = DEFAULT_PLANT) -> tuple[dict | None, bytes | None, str]:
    """``(record, trace_bytes, "")`` for a finished run that verifies, else
    ``(None, None, why)``; ``why`` is "" when the run simply is not there."""
    runs = Path(out_dir) / "runs"
    path, npz = runs / f"{name}.json", runs / f"{name}.npz"
    if not path.exists() and not npz.exists():
        return None, None, ""
    if not path.is_file():
        return None, None, f"{path.name} is {'a folder' if path.is_dir() else 'missing'}"
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return None, None, f"{path.name} is not valid JSON ({type(exc).__name__})"
    if not isinstance(record, dict):
        return None, None, f"{path.name} holds a {type(record).__name__}, not a run record"
    missing = [k for k in RECORD_FIELDS if k not in record]
    if missing:
        return None, None, f"{path.name} lacks {', '.join(missing)}"
    if record_digest(record) != record["record_sha256"]:
        return None, None, f"{path.name} was changed after it was written (its hash does not match)"
    if record["key"] != run_key(name, duration_s, seed, plant):
        return None, None, (f"{path.name} has other settings ({_key_text(record['key'])}) "
                            f"than this reproduction ({_key_text(run_key(name, duration_s, seed, plant))})")
    if not npz.is_file():
        return None, None, f"{npz.name} is {'a folder' if npz.is_dir() else 'missing'}"
    data = npz.read_bytes()
    trace = record["trace"]
    if not isinstance(trace, dict) or sha256(data) != trace.get("sha256"):
        return None, None, f"{npz.name} is not the trace its record describes (hash differs)"
    return record, data, ""


def _key_text(key: Any) -> str:
    if not isinstance(key, dict):
        return repr(key)
    return ", ".join(f"{k}={key.get(k)!r}" for k in ("duration_s", "seed", "plant", "version", "schema"))


def load_finished(name: str, duration_s: float, seed: int, out_dir: Path,
                  plant: str = DEFAULT_PLANT) -> dict | None:
    """The record of a finished run that verifies (see ``verify_run``), else None."""
    return verify_run(name, duration_s, seed, Path(out_dir), plant)[0]


def validate(out_dir: Any, duration_s: Any, experiments: Any, seed: Any, jobs: Any) -> Path:
    """Every argument of ``reproduce`` checked before any work; ``ValueError`` names it."""
    out = check_output_dir("--out", out_dir)
    check_number("--duration", duration_s, MIN_DURATION_S, MAX_DURATION_S)
    if isinstance(experiments, str) or not experiments:
        raise ValidationError(f"--experiments must name one or more of {', '.join(EXPERIMENTS)}, "
                              f"got {experiments!r}")
    for e in experiments:
        if e not in EXPERIMENTS:
            raise ValidationError(f"unknown experiment {e!r}; choose from {', '.join(EXPERIMENTS)}")
    check_unique("--experiments", experiments)
    check_seed("--seed", seed)
    if jobs is not None:
        check_int("--jobs", jobs, 1, MAX_JOBS)
    backend()  # FARA_GYM_BACKEND: a bad value is refused here, not inside a worker
    return out


def _note(text: str) -> None:
    print(f"reproduce: {text}", file=sys.stderr, flush=True)


def _watch_parent(parent: int) -> None:
    """Pool initializer: exit this worker as soon as its parent is gone (after a kill -9
    of the main process, the workers would otherwise finish and wait for ever, re-parented
    to PID 1). A daemon thread polls the parent pid twice a second."""
    def watch():
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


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
    """Run the experiments, write tables.md, the figures and results.json; return the results.

    Every argument is checked first (``ValueError``, nothing written); the output folder
    is then locked against a second reproduction writing into it. ``plant``: a name of
    ``fara_gym.plants.PLANTS``, recorded in every run's key and in results.json.
    """
    if not isinstance(plant, str) or plant not in PLANTS:
        raise ValueError(f"--plant must be one of {tuple(PLANTS)}, got {plant!r}")
    out = validate(out_dir, duration_s, experiments, seed, jobs)
    names = [n for e in experiments for n in EXPERIMENTS[e]]
    with writing(out, "reproduction", ("tables.md", "results.json", *FIGURE_FILES), ("runs",)):
        for name in remove_stale_temporaries(out / "runs"):
            _note(f"removed {name}, left by an interrupted write")
        with staged(out, last="results.json") as stage:
            return _reproduce_locked(out, names, duration_s, seed, jobs, force, figures, plant,
                                     stage)


@dataclass
class _Runs:
    """One reproduction's settings and what it has so far: the records of finished runs,
    their verified traces, and the figures drawn (file names, or the pool's futures)."""

    out: Path
    names: list[str]
    duration_s: float
    seed: int
    plant: str
    records: dict[str, dict] = field(default_factory=dict)
    traces: dict[str, dict] = field(default_factory=dict)
    drawn: dict[str, Any] = field(default_factory=dict)
    to_draw: dict[str, tuple[str, ...]] = field(default_factory=dict)
    stage: Any = None  # tables, figures and results go here, published together (io.staged)

    @property
    def dest(self) -> Path:
        return self.stage.path if self.stage is not None else self.out

    def reuse_finished(self) -> None:
        for n in self.names:
            rec, _, why = verify_run(n, self.duration_s, self.seed, self.out, self.plant)
            if rec is not None:
                self.records[n] = rec
            elif why:
                _note(f"runs/{why}; rerunning {n}")

    def checked(self, n: str) -> dict:
        """A finished run's trace, read back once and checked against its record: the
        figures draw these bytes, so tables and figures describe the same runs."""
        rec, data, why = verify_run(n, self.duration_s, self.seed, self.out, self.plant)
        if rec is None or rec["record_sha256"] != self.records[n]["record_sha256"]:
            raise RuntimeError(f"runs/{n} changed while this reproduction ran ({why or 'replaced'}); "
                               f"is another process writing to {self.out}?")
        return dict(np.load(io.BytesIO(data)))

    def submit_ready(self, pool: ProcessPoolExecutor) -> None:
        """Each figure goes to the pool as soon as every run it draws is finished (Fig. 4
        while Example 2 still runs), so drawing overlaps the simulation."""
        for fig, needs in self.to_draw.items():
            if fig not in self.drawn and all(r in self.records for r in needs):
                for r in needs:
                    if r not in self.traces:
                        self.traces[r] = self.checked(r)
                self.drawn[fig] = pool.submit(_draw_figure, str(self.dest), fig,
                                              {r: self.traces[r] for r in needs})


def _reproduce_locked(out: Path, names: list[str], duration_s: float, seed: int,
                      jobs: int | None, force: bool, figures: bool,
                      plant: str = DEFAULT_PLANT, stage: Any = None) -> dict:
    """The runs into ``out/runs``; tables, figures and results into ``stage``."""
    runs = _Runs(out, names, duration_s, seed, plant, stage=stage)
    if not force:
        runs.reuse_finished()
    # Longest runs first, so that the pool's two workers finish together.
    todo = sorted((n for n in names if n not in runs.records), key=lambda n: -COST.get(n, 1.0))
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo) or 1))
    bar = _progress(len(names))
    bar.update(len(runs.records))
    start = time.perf_counter()
    figure_error = _figures_unavailable() if figures else None
    if figure_error:
        print(f"figures skipped ({figure_error}); install the 'repro' extra for them")
    if figures and not figure_error:
        runs.to_draw = figure_runs(names)
    if todo and jobs == 1:
        for n in todo:
            runs.records[n] = run_one(n, duration_s, seed, str(out), plant)
            bar.set_postfix_str(n)
            bar.update()
    elif todo:
        _run_in_pool(runs, todo, jobs, bar)
    bar.close()
    for n in names:  # every run checked at the end (again): none changed while others ran
        trace = runs.checked(n)
        runs.traces.setdefault(n, trace)
    return _write_results(runs, figures and not figure_error, start)


def _run_in_pool(runs: _Runs, todo: list[str], jobs: int, bar: Any) -> None:
    """The runs of ``todo`` on ``jobs`` worker processes, each figure drawn there too as
    soon as its runs are finished."""
    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    with ProcessPoolExecutor(jobs, mp_context=mp.get_context(method),
                             initializer=_watch_parent, initargs=(os.getpid(),)) as pool:
        futures = {pool.submit(run_one, n, runs.duration_s, runs.seed, str(runs.out), runs.plant): n
                   for n in todo}
        runs.submit_ready(pool)
        for fut in as_completed(futures):
            runs.records[futures[fut]] = fut.result()
            bar.set_postfix_str(futures[fut])
            bar.update()
            runs.submit_ready(pool)
        runs.drawn = {fig: f.result() for fig, f in runs.drawn.items()}


def _write_results(runs: _Runs, figures: bool, start: float) -> dict:
    """Draw the figures not drawn yet, then write tables.md and, last, results.json (into
    the stage: a figure this reproduction did not draw is removed in the same publish)."""
    out = runs.dest
    for fig, needs in runs.to_draw.items():
        if fig not in runs.drawn:  # sequential runs, or every run reused: drawn here
            runs.drawn[fig] = draw_one(out, fig, {r: runs.traces[r] for r in needs})
    results = assemble({n: runs.records[n] for n in runs.names}, runs.duration_s, runs.seed,
                       time.perf_counter() - start, runs.plant)
    write_text(out / "tables.md", tables_markdown(results))
    stale = sorted(FIGURE_FILES)
    if figures:
        results["figures"] = [runs.drawn[f] for f in FIGURE_FILES if runs.drawn.get(f)]
        # A figure of an earlier reproduction that this one did not draw would show
        # other runs beside these results: remove it.
        stale = sorted(set(FIGURE_FILES) - set(results["figures"]))
    if runs.stage is not None:
        runs.stage.remove += stale
    else:
        for name in stale:
            (runs.out / name).unlink(missing_ok=True)
    write_json(out / "results.json", results)  # last: it describes the files above
    return results


def _figures_unavailable() -> str | None:
    """Why the figures cannot be drawn here (matplotlib missing), or None; checked without
    importing matplotlib, which only the processes that draw need."""
    import importlib.util

    return None if importlib.util.find_spec("matplotlib") else "No module named 'matplotlib'"


def _draw_figure(out: str, figure: str, traces: dict[str, dict]) -> str | None:
    """A pool task: draw one figure from the verified traces it reads."""
    return draw_one(Path(out), figure, traces)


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
        # The runs these results come from: name -> the run record's own hash; tables.md
        # carries the digest of this mapping.
        "runs": {n: r["record_sha256"] for n, r in records.items()},
    }
    results["runs_digest"] = json_digest(results["runs"])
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
