"""The RL study on Ray Tune: a grid over design × seed, each trial one training run whose
checkpoints at a log-spaced list of budgets are evaluated on a held-out suite.

The budget axis of the grid is the trial's own time axis: a trial trains once to its
largest budget, keeps the checkpoints at the smaller ones, and reports one Tune result per
budget (``training_iteration`` = budget index), so a learning curve costs one run, not one
run per budget. Everything a trial makes is a file under ``out/`` written atomically and
skipped when present, so a study killed at any moment and restarted (Tune restores its own
experiment state from ``out/tune``) repeats no finished training run or evaluation:

    out/runs/<design>_<seed>/            the training run (fara-gym train's folder)
    out/runs/<design>_<seed>/budget_<n>/ the agent at n agent steps (saved during training)
    out/evals/<suite>_<duration>s/<label>.json   one candidate's per-episode metrics

``gather(out)`` turns those files into ``summary.md``, ``summary.json`` and
``learning_curves.png``. Ray is only needed to run the grid (the ``study`` extra);
``run_trial`` and ``gather`` work without it.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from agents.suite_eval import BASELINE, run_suite, summary
from agents.suites import suite
from fara_gym.experiments.io import atomic_write, write_json, write_text

CONTROLLERS = ("A1", "A2", "A3", "A4", "CT")


@dataclass(frozen=True)
class Design:
    """One trained configuration of the study (``curve`` groups designs on one learning curve)."""

    mode: str
    algo: str
    budgets: tuple[int, ...]
    checkpoint_freq: int
    scenario: str = "suite:train"
    overrides: tuple[str, ...] = ()
    curve: str = ""


# The pure PPO designs without reward normalisation (ppo.yml's pure block normalises
# rewards); they keep the setting they were run with, so a rerun repeats them.
_RAW_REWARD = ("normalize.norm_reward=false",)

DESIGNS: dict[str, Design] = {
    # The default residual (agents/hyperparams/sac.yml: per-joint gate floors from A4 on the
    # training distribution), trained on the training distribution; budgets on a log scale.
    "residual": Design("residual", "sac", (2_000, 5_000, 10_000, 20_000), 1_000, curve="residual SAC"),
    # Pure PPO (agents/hyperparams/ppo.yml), seeds 1-4 to 100k; seed 0 to 600k = 10x the
    # sweep's 60k (pure_ppo_long: the same configuration, its first budgets on the
    # same curve).
    "pure_ppo": Design("pure", "ppo", (20_000, 100_000), 20_000, overrides=_RAW_REWARD, curve="pure PPO"),
    "pure_ppo_long": Design("pure", "ppo", (20_000, 100_000, 200_000, 600_000), 20_000, overrides=_RAW_REWARD,
                            curve="pure PPO"),
    # The pure sweep, one seed each at 100k (what the residual's tuning varied): half the
    # action scale; a 10x smaller termination penalty; the residual's log-error reward.
    "pure_ppo_halfscale": Design("pure", "ppo", (20_000, 100_000), 20_000,
                                 overrides=("env_kwargs.scale=[50.0, 150.0, 75.0]",) + _RAW_REWARD,
                                 curve="pure PPO, half action scale"),
    "pure_ppo_term1e3": Design("pure", "ppo", (20_000, 100_000), 20_000,
                               overrides=("env_kwargs.termination_penalty=1000.0",) + _RAW_REWARD,
                               curve="pure PPO, termination penalty 1e3"),
    "pure_ppo_logerr": Design("pure", "ppo", (20_000, 100_000), 20_000,
                              overrides=("env_kwargs.log_error_weight=0.1",) + _RAW_REWARD,
                              curve="pure PPO, log-error reward"),
    # Added after the study, not in the default grid: one factor the residual's tuning had
    # and the pure sweep did not, the residual's initial action std (log_std_init -2: std
    # 0.14 x the 100/300/150 N·m scale instead of 1 x it).
    "pure_ppo_std": Design("pure", "ppo", (20_000, 50_000, 100_000, 200_000, 400_000), 10_000,
                           overrides=("policy_kwargs.log_std_init=-2.0",) + _RAW_REWARD,
                           curve="pure PPO, log_std_init -2 (after the study)"),
    # Reward normalisation (VecNormalize's norm_reward, the RL Zoo's usual setting for PPO
    # on continuous control), the one factor of the pure block the sweep left alone. Without
    # it PPO's returns are O(10^3-10^4) (a 3 rad error costs ~10 per physics step, the
    # termination penalty 10^4) and its value targets swamp the policy's gradient; seed 0 on
    # to 600k (10x the sweep's 60k) as for the default.
    "pure_ppo_normrew": Design("pure", "ppo", (20_000, 50_000, 100_000, 200_000), 10_000,
                               overrides=("normalize.norm_reward=true",),
                               curve="pure PPO, reward normalised"),
    "pure_ppo_normrew_long": Design("pure", "ppo", (20_000, 50_000, 100_000, 200_000, 400_000, 600_000), 10_000,
                                    overrides=("normalize.norm_reward=true",),
                                    curve="pure PPO, reward normalised"),
    # The pure sweep again, with normalised rewards (one seed each to 200k):
    # half the action scale, the residual's log-error reward, the residual's initial std.
    "pure_ppo_normrew_halfscale": Design("pure", "ppo", (50_000, 100_000, 200_000), 10_000,
                                         overrides=("normalize.norm_reward=true",
                                                    "env_kwargs.scale=[50.0, 150.0, 75.0]"),
                                         curve="pure PPO, reward normalised, half action scale"),
    "pure_ppo_normrew_logerr": Design("pure", "ppo", (50_000, 100_000, 200_000), 10_000,
                                      overrides=("normalize.norm_reward=true", "env_kwargs.log_error_weight=0.1"),
                                      curve="pure PPO, reward normalised, log-error reward"),
    "pure_ppo_normrew_std": Design("pure", "ppo", (50_000, 100_000, 200_000), 10_000,
                                   overrides=("normalize.norm_reward=true", "policy_kwargs.log_std_init=-2.0"),
                                   curve="pure PPO, reward normalised, log_std_init -2"),
    # The same on 16 batched arms (suite:train runs on the one-world stack):
    # n_envs 16 makes each rollout 16 x 512 steps, so it is its own configuration;
    # budgets to 3M (50x the sweep's 60k), one seed.
    "pure_ppo_normrew_16arms": Design("pure", "ppo", (200_000, 1_000_000, 3_000_000), 200_000,
                                      overrides=("normalize.norm_reward=true", "n_envs=16"),
                                      curve="pure PPO, reward normalised, 16 batched arms"),
    # Pure SAC (agents/hyperparams/sac.yml's pure block) at the residual's budgets.
    "pure_sac": Design("pure", "sac", (5_000, 20_000), 5_000, curve="pure SAC"),
    # Not in the default grid: pure SAC with the reward normalisation that made pure PPO
    # hold the arm, two seeds to 50k (2.5x pure_sac's 20k, at which pure SAC with raw
    # rewards left the workspace on every test episode).
    "pure_sac_normrew": Design("pure", "sac", (5_000, 20_000, 50_000), 5_000,
                               overrides=("normalize.norm_reward=true",),
                               curve="pure SAC, reward normalised"),
    # Not in the default grid: the one variant tried after the default's first test
    # numbers (docs/rl_results.md), chosen on training episodes (scripts/rl_gate_replay.py
    # on the train suite): the residual only where it pushes a joint toward its reference.
    "residual_restoring": Design("residual", "sac", (2_000, 5_000, 10_000), 1_000,
                                 overrides=("env_kwargs.restoring_only=true",),
                                 curve="residual SAC, restoring only (post hoc)"),
    # A design of the study on the printed plant reading (5e-3 rad floor), kept so its runs
    # can be gathered.
    "residual_nofilter": Design("residual", "sac", (3_000, 10_000, 20_000), 1_000,
                                overrides=("env_kwargs.residual_filter_s=0.0",),
                                curve="residual SAC, no filter"),
}

# The documented study: (design, seeds), the longest trial first. The reward-normalised
# pure PPO (the pure block's default): seed 0 to 600k, seeds 1-4 to 200k on the same curve,
# and the 16-arm run to 3M.
DEFAULT_GRID: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("pure_ppo_normrew_16arms", (0,)),
    ("pure_ppo_long", (0,)),
    ("pure_ppo_normrew_long", (0,)),
    ("controllers", (0,)),
    ("pure_ppo_normrew", (1, 2, 3, 4)),
    ("pure_ppo_normrew_halfscale", (0, 1, 2, 3, 4)),  # seeds 1-4 after seed 0's test numbers (post hoc)
    ("pure_ppo_normrew_logerr", (0,)),
    ("pure_ppo_normrew_std", (0,)),
    ("residual", (0, 1, 2, 3, 4)),
    ("pure_ppo", (1, 2, 3, 4)),
    ("pure_ppo_halfscale", (0,)),
    ("pure_ppo_term1e3", (0,)),
    ("pure_ppo_logerr", (0,)),
    ("pure_sac", (0,)),
)


def grid_specs(grid=DEFAULT_GRID, designs: dict[str, Design] | None = None) -> list[dict[str, Any]]:
    """The trial list: one dict per (design, seed), the design's fields included, so a
    trial needs nothing but its config (and a custom design travels with it)."""
    designs = DESIGNS if designs is None else designs
    specs = []
    for name, seeds in grid:
        if name != "controllers" and name not in designs:
            raise ValueError(f"unknown design {name!r}; choose from controllers, {', '.join(designs)}")
        for seed in seeds:
            d = {} if name == "controllers" else asdict(designs[name])
            specs.append({"design": name, "seed": int(seed), **d})
    return specs


# ---------------------------------------------------------------- one trial
def eval_dir(out: Path, suite_name: str, duration_s: float) -> Path:
    return Path(out) / "evals" / f"{suite_name}_{duration_s:g}s"


def _cached_eval(path: Path, label: str, build: Callable, suite_name: str,
                 duration_s: float) -> dict[str, dict]:
    """Per-episode metrics of one candidate, computed once and kept in ``path``."""
    if path.is_file():
        return json.loads(path.read_text())
    results = run_suite(suite(suite_name), [(label, build)], duration_s, progress=False)[label]
    write_json(path, results)
    return results


def controller_results(out: Path, suite_name: str, duration_s: float,
                       names: tuple[str, ...] = CONTROLLERS) -> dict[str, dict]:
    from agents.evaluate import build_candidates

    folder = eval_dir(out, suite_name, duration_s)
    return {label: _cached_eval(folder / f"{label}.json", label, build, suite_name, duration_s)
            for label, build in build_candidates(list(names), [])}


def _old_checkpoint(run: Path, budget: int) -> Path:
    # Runs trained before the checkpoint folders of agents/checkpoints.py kept the policy at
    # each budget as checkpoints/rl_model_<n>_steps.zip.
    return run / "checkpoints" / f"rl_model_{budget}_steps.zip"


def _snapshot(run: Path, budget: int) -> Path:
    """``run/budget_<n>``: the agent at ``budget`` agent steps (written by training's
    snapshot callback; for older runs, made from their kept checkpoint)."""
    dest = run / f"budget_{budget}"
    if (dest / "config.json").is_file():
        return dest
    model = _old_checkpoint(run, budget)
    norm = run / "checkpoints" / f"rl_model_vecnormalize_{budget}_steps.pkl"
    if not model.is_file():
        raise RuntimeError(f"{run}: no agent at {budget} steps")
    dest.mkdir(exist_ok=True)
    for src, name in ((model, "model.zip"), (norm, "vecnormalize.pkl")):
        if src.is_file():
            atomic_write(dest / name, lambda f, s=src: f.write(s.read_bytes()), binary=True)
    config = json.loads((run / "config.json").read_text())
    config["timesteps"] = budget
    write_json(dest / "config.json", config)  # last: its presence marks the snapshot complete
    return dest


def train_run(out: Path, spec: dict[str, Any], progress: bool = False) -> Path:
    """Train (or resume, or skip) the run of ``spec``; return its folder."""
    from agents.train import train

    run = Path(out) / "runs" / f"{spec['design']}_{spec['seed']}"
    budgets = tuple(spec["budgets"])
    if (run / "model.zip").is_file():
        return run
    from agents import checkpoints as ckpt

    resume = ckpt.latest(run / "checkpoints") is not None
    start = time.time()
    if not (run / "started.json").is_file():  # the first start (train rewrites config.json on resume)
        write_json(run / "started.json", {"time": start})
    train(spec["mode"], spec["algo"], max(budgets), spec["seed"], run, scenario=spec["scenario"],
          overrides=list(spec["overrides"]), eval_freq=10**12, checkpoint_freq=spec["checkpoint_freq"],
          resume=resume, progress_bar=progress, snapshot_steps=budgets)
    timing = {"wall_s": time.time() - start, "resumed": resume}
    write_json(run / "timing.json", timing)
    return run


def budget_seconds(run: Path, budget: int) -> float:
    """Wall time from the run's first start (``started.json``) to the checkpoint at
    ``budget`` [s] (includes any pause of a killed and resumed run)."""
    started = run / "started.json"
    start = (json.loads(started.read_text())["time"] if started.is_file()
             else (run / "config.json").stat().st_mtime)
    old = _old_checkpoint(run, budget)
    made = old if old.is_file() else run / f"budget_{budget}" / "model.zip"
    return made.stat().st_mtime - start


def headline(agent: dict[str, dict], baseline: dict[str, dict], suite_name: str) -> dict[str, float]:
    """Scalar results of one agent on the suite for Tune: harm fractions, diverged episodes
    and the hard half's median relative steady-state RMSE on A4's worst joint."""
    s = summary({BASELINE: baseline, "agent": agent}, suite(suite_name))["agent"]
    out = {"harm": s["harm"]["fraction"], "harm_worst": s["harm"]["worst"],
           "harm_all_metrics": s["harm_all_metrics"]["fraction"], "diverged": s["diverged"]}
    for group in ("easy", "hard"):
        if group in s:
            out[f"{group}_rel_steady_worst_joint"] = s[group]["rel_steady_worst_joint"]
    return out


def run_trial(config: dict[str, Any], report: Callable[[dict], None] | None = None) -> list[dict]:
    """One trial: ``config = {"trial": spec, "study": {"out", "suite", "duration_s"}}``.
    Trains the run, evaluates each budget's agent (or, for ``controllers``, A1–A4 and CT) on
    the suite and reports one result per budget; returns the reported results."""
    from agents.policy import AgentPolicy

    spec, study = config["trial"], config["study"]
    out, suite_name, duration = Path(study["out"]), study["suite"], float(study["duration_s"])
    results: list[dict] = []

    def emit(r: dict) -> None:
        results.append(r)
        if report is not None:
            report(r)

    if spec["design"] == "controllers":
        ctrl = controller_results(out, suite_name, duration)
        for name, res in ctrl.items():
            emit({"design": "controllers", "candidate": name,
                  "diverged": sum(r["terminated"] for r in res.values())})
        return results
    run = train_run(out, spec)
    # After training: the controllers trial, started first, has usually cached it by then.
    baseline = controller_results(out, suite_name, duration, (BASELINE,))[BASELINE]
    for budget in spec["budgets"]:
        agent_dir = _snapshot(run, budget)
        label = f"{spec['design']}_{spec['seed']}_{budget}"
        agent = AgentPolicy(agent_dir)
        res = _cached_eval(eval_dir(out, suite_name, duration) / f"{label}.json", label,
                           lambda env, a=agent: (a.wrap(env), a), suite_name, duration)
        emit({"design": spec["design"], "seed": spec["seed"], "budget": budget,
              "wall_s": budget_seconds(run, budget), **headline(res, baseline, suite_name)})
    return results


# ---------------------------------------------------------------- the grid on Ray Tune
def run_study(out: str | Path, grid=DEFAULT_GRID, designs: dict[str, Design] | None = None,
              suite_name: str = "test", duration_s: float = 13.0, address: str | None = None,
              cpus: int | None = None, concurrent: int | None = None) -> Path:
    """Run (or resume) the grid on Ray Tune, then ``gather``. ``address``: an existing Ray
    cluster (``ray start --head`` on one machine, ``ray start --address`` on the others;
    ``out`` must then be a folder every node sees); None: Ray in this process, ``cpus``
    logical CPUs (default: all). One CPU per trial."""
    out = Path(out).resolve()
    # Every input checked first: a bad one is named whether or not Ray is installed.
    suite(suite_name)
    if not duration_s > 1.5:
        raise ValueError(f"duration must be > 1.5 s (the steady-state window starts there), got {duration_s}")
    specs = grid_specs(grid, designs)
    try:
        import ray
        from ray import tune
    except ImportError:
        raise ValueError("the RL study needs Ray Tune: pip install \".[study]\"") from None
    study = {"out": str(out), "suite": suite_name, "duration_s": float(duration_s)}
    out.mkdir(parents=True, exist_ok=True)
    (out / "runs").mkdir(exist_ok=True)
    if address:
        ray.init(address=address)
    else:
        ray.init(num_cpus=cpus, include_dashboard=False, configure_logging=False)
    try:
        trainable = tune.with_resources(_tune_trainable, {"cpu": 1})
        path = out / "tune" / "rl_study"
        param_space = {"trial": tune.grid_search(specs), "study": study}
        if tune.Tuner.can_restore(str(path)):
            tuner = tune.Tuner.restore(str(path), trainable, resume_errored=True, param_space=param_space)
        else:
            tuner = tune.Tuner(trainable, param_space=param_space,
                               tune_config=tune.TuneConfig(max_concurrent_trials=concurrent),
                               run_config=tune.RunConfig(name="rl_study", storage_path=str(out / "tune"),
                                                         verbose=1))
        grid_result = tuner.fit()
        errors = [str(r.error) for r in grid_result if r.error is not None]
    finally:
        ray.shutdown()
    gather(out, suite_name, duration_s)
    if errors:
        raise RuntimeError(f"{len(errors)} trial(s) failed; rerun to resume. First: {errors[0]}")
    return out


def _tune_trainable(config: dict[str, Any]) -> None:
    import torch
    from ray import tune

    torch.set_num_threads(1)
    run_trial(config, report=tune.report)


# ---------------------------------------------------------------- tables and figures
def _collect(out: Path, suite_name: str, duration_s: float) -> dict[str, Any]:
    folder = eval_dir(out, suite_name, duration_s)
    base_path = folder / f"{BASELINE}.json"
    if not base_path.is_file():
        raise ValueError(f"{folder} has no {BASELINE} results: nothing to gather")
    baseline = json.loads(base_path.read_text())
    rows = []
    for run in sorted((out / "runs").glob("*_*")):
        if not (run / "config.json").is_file():
            continue
        design, seed = run.name.rsplit("_", 1)
        for snap in sorted(run.glob("budget_*"), key=lambda p: int(p.name.split("_")[1])):
            budget = int(snap.name.split("_")[1])
            res_path = folder / f"{design}_{seed}_{budget}.json"
            if not res_path.is_file():
                continue
            res = json.loads(res_path.read_text())
            d = DESIGNS.get(design)
            rows.append({"design": design, "curve": d.curve if d and d.curve else design,
                         "seed": int(seed), "budget": budget, "wall_s": budget_seconds(run, budget),
                         "results": res, **headline(res, baseline, suite_name)})
    controllers = {p.stem: json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))
                   if p.stem in CONTROLLERS}
    return {"baseline": baseline, "rows": rows, "controllers": controllers}


def _spread(values: list[float], pct: bool = False) -> str:
    v = np.asarray(values, float)
    def f(x: float) -> str:
        if np.isnan(x):
            return "—"
        if not np.isfinite(x):
            return "inf"
        return f"{100 * x:+.0f}%" if pct else f"{x:.3g}"

    if len(v) == 1:
        return f(v[0])
    return f"{f(np.mean(v))} [{f(v.min())}, {f(v.max())}]"


def gather(out: str | Path, suite_name: str = "test", duration_s: float = 13.0) -> dict[str, Any]:
    """summary.md (learning curves, the last budget's suite table, controllers, harm),
    summary.json and learning_curves.png from the files under ``out``."""
    out = Path(out)
    data = _collect(out, suite_name, duration_s)
    episodes = suite(suite_name)
    rows = data["rows"]
    curves: dict[tuple[str, int], list[dict]] = {}
    for r in rows:
        curves.setdefault((r["curve"], r["budget"]), []).append(r)
    lines = [f"# RL study on suite `{suite_name}` ({len(episodes)} episodes of {duration_s:g} s)", "",
             "Mean [min, max] over seeds. harm = fraction of test episodes where the agent is "
             f"worse than {BASELINE} alone by > 5% on some joint's steady-state RMSE or max |e| "
             "after 1.5 s (or diverges); all-metric harm adds transient RMSE and chattering. "
             f"hard/easy rel. = median over that half's episodes of (agent / {BASELINE} − 1) of the "
             f"steady-state RMSE on the joint where {BASELINE}'s is largest.", "",
             "| curve | agent steps | seeds | wall time [s] | harm | all-metric harm | diverged episodes | hard rel. steady RMSE | easy rel. steady RMSE |",
             "|---|---|---|---|---|---|---|---|---|"]
    for (curve, budget), rs in sorted(curves.items()):
        lines.append(f"| {curve} | {budget} | {len(rs)} | {_spread([r['wall_s'] for r in rs])} | "
                     f"{_spread([r['harm'] for r in rs], True)} | {_spread([r['harm_all_metrics'] for r in rs], True)} | "
                     f"{_spread([r['diverged'] for r in rs])} | "
                     f"{_spread([r.get('hard_rel_steady_worst_joint', np.nan) for r in rs], True)} | "
                     f"{_spread([r.get('easy_rel_steady_worst_joint', np.nan) for r in rs], True)} |")
    # The last budget of each curve, every seed, beside the controllers: suite medians.
    final: dict[str, dict] = {f"{k}": v for k, v in data["controllers"].items()}
    for curve in sorted({r["curve"] for r in rows}):
        top = max(r["budget"] for r in rows if r["curve"] == curve)
        for r in rows:
            if r["curve"] == curve and r["budget"] == top:
                final[f"{r['design']}_{r['seed']}_{top}"] = r["results"]
    if BASELINE not in final:
        final[BASELINE] = data["baseline"]
    s = summary(final, episodes)
    lines += ["", "## Per candidate at its largest budget (medians over episodes; J1, J2, J3)", "",
              "| candidate | diverged | half | RMSE 0–1.5 s [rad] | RMSE 1.5 s–end [rad] | max \\|e\\| after 1.5 s [rad] | chattering [N·m] | harm | worst excess |",
              "|---|---|---|---|---|---|---|---|---|"]
    for label, r in s.items():
        for group in ("easy", "hard"):
            if group not in r:
                continue
            g = r[group]
            h = r.get("harm")
            lines.append(f"| {label} | {r['diverged']} | {group} | "
                         + " | ".join(", ".join(f"{x:.2g}" for x in g[m]) for m in
                                      ("rmse_transient", "rmse_steady", "max_abs_error_steady", "chattering"))
                         + (f" | {100 * h['fraction']:.0f}% | {100 * h['worst']:+.1f}% ({h['worst_at']}) |" if h else " | — | — |"))
    lines += _per_seed_table(rows, data["baseline"], episodes)
    text = "\n".join(lines) + "\n"
    write_text(out / "summary.md", text)
    write_json(out / "summary.json", {"suite": suite_name, "duration_s": duration_s,
                                      "learning_curves": [{k: v for k, v in r.items() if k != "results"} for r in rows],
                                      "final": s})
    try:
        _plot_curves(curves, out / "learning_curves.png")
    except ImportError:
        pass
    return {"rows": rows, "final": s, "markdown": text}


def _per_seed_table(rows: list[dict], baseline: dict[str, dict], episodes) -> list[str]:
    """Each run at its largest budget: harm, the harmed episodes with their worst excess,
    and per hard episode the change of the steady-state RMSE on the joint A4 holds worst."""
    from agents.suite_eval import harm, relative

    hard = [e.name for e in episodes if e.hard]
    lines = ["", "## Per run at its largest budget", "",
             "Per hard episode: (agent / A4 − 1) of the steady-state RMSE on the joint A4 holds worst there.", "",
             "| run | agent steps | harm | harmed episodes (worst excess) | " + " | ".join(hard) + " |",
             "|---|---|---|---|" + "---|" * len(hard)]
    top: dict[tuple[str, int], dict] = {}
    for r in rows:
        key = (r["design"], r["seed"])
        if key not in top or r["budget"] > top[key]["budget"]:
            top[key] = r
    for (design, seed), r in sorted(top.items()):
        h = harm(r["results"], baseline)
        harmed = ", ".join(f"{n} {100 * h['worst_per_episode'][n]:+.0f}%" for n in h["harmed"])
        cells = ""
        if hard:  # (the paper suite has none)
            base = {n: baseline[n] for n in hard}
            rel = relative({n: r["results"][n] for n in hard}, base, "rmse_steady")
            worst = np.argmax(np.nan_to_num(np.array([base[n]["rmse_steady"] for n in hard], float),
                                            nan=-1.0), axis=1)
            cells = " | ".join("inf" if not np.isfinite(x) else f"{100 * x:+.0f}%"
                               for x in rel[np.arange(len(hard)), worst])
        lines.append(f"| {design}_{seed} | {r['budget']} | {100 * h['fraction']:.0f}% | {harmed or '—'} | {cells} |")
    return lines


def _diverged_at(curves: dict[tuple[str, int], list[dict]], key: str) -> float:
    """Where a diverged value (an infinite ratio) is drawn: a decade above every finite
    value of ``key`` on any curve (at least +1000%), so it never looks better than one."""
    finite = [r[key] for rs in curves.values() for r in rs if np.isfinite(r.get(key, np.nan))]
    return max(10.0, 10.0 * max(finite, default=0.0))


def _plot_curves(curves: dict[tuple[str, int], list[dict]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({c for c, _ in curves})
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.6 + 0.18 * len(names)))
    panels = (("harm", "harm fraction (test suite)", False),
              ("hard_rel_steady_worst_joint", "hard half: steady RMSE vs A4 − 1", True),
              ("easy_rel_steady_worst_joint", "easy half: steady RMSE vs A4 − 1", True))
    # One colour and marker per curve (the default cycle has 10 colours and the study more
    # curves than that, so two curves would share a colour).
    colours = plt.get_cmap("tab20")(np.linspace(0.0, 1.0, 20))
    markers = "osD^v<>pX*"
    for i, curve in enumerate(names):
        budgets = sorted(b for c, b in curves if c == curve)
        style = {"color": colours[(2 * i) % 20 if i < 10 else (2 * i + 1) % 20], "marker": markers[i % len(markers)]}
        for k, (key, title, symlog) in enumerate(panels):
            vals = [np.array([r.get(key, np.nan) for r in curves[(curve, b)]], float) for b in budgets]
            vals = [np.where(np.isfinite(v), v, _diverged_at(curves, key)) for v in vals]
            mean = [v.mean() for v in vals]
            ax[k].plot(budgets, mean, label=f"{curve} (mean)", **style)
            ax[k].fill_between(budgets, [v.min() for v in vals], [v.max() for v in vals], alpha=0.2,
                               color=style["color"])
            ax[k].set_xscale("log")
            ax[k].set_title(title)
            ax[k].set_xlabel("agent steps")
            if symlog:
                ax[k].set_yscale("symlog", linthresh=0.1)
    # Below the panels, where it covers no curve.
    fig.legend(*ax[0].get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0.0, 0.05 + 0.035 * len(names) / 3, 1.0, 1.0))
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110), binary=True)
    plt.close(fig)
