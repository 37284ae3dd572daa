"""``fara-gym evaluate --suite NAME``: every candidate on a suite's episodes, per-episode and
aggregate numbers, and the harm table against AFxTSMC alone.

Metrics per episode and joint (computed at every 1 kHz physics step, as for a
controller): RMSE 0–1.5 s (transient), RMSE 1.5 s–end (steady state), max |e| after 1.5 s,
chattering Σ|Δτ|, and whether the episode diverged (ended by the env's bounds).

Harm: a candidate *harms* an episode when, on some joint, one of the ``HARM_METRICS``
(steady-state RMSE and max |e| after 1.5 s: the harm bar) is worse than AFxTSMC's by
more than ``HARM_TOLERANCE`` (5 %), or when it diverges where AFxTSMC did not. The same
table over all four metrics (``ALL_METRICS``) is reported beside it, so a transient or
chattering cost is visible too.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from agents.evaluate import build_candidates, run_episode
from agents.suites import Episode, suite
from fara_gym.experiments.io import file_digests, staged, write_json, write_text, writing

BASELINE = "A4"
HARM_TOLERANCE = 0.05  # relative: worse than A4 by more than 5 % counts as harm
HARM_METRICS = ("rmse_steady", "max_abs_error_steady")
ALL_METRICS = ("rmse_transient", "rmse_steady", "max_abs_error_steady", "chattering")
LABELS = {"rmse_transient": "RMSE 0–1.5 s", "rmse_steady": "RMSE 1.5 s–end",
          "max_abs_error_steady": "max \\|e\\| after 1.5 s", "chattering": "chattering"}  # markdown-escaped


# The residual's dead band, from A4 alone on training-distribution episodes only (the
# ``design`` suite), fixed before any agent met the test suite (docs/rl_results.md):
# A4 holds each joint at its precision on at least three quarters of the training
# episodes (on the identified plant, 31–38 of 40 per joint at 1–6e-6 rad; the rest are
# payload ≥ 7.5 kg with mismatch, where it loses joint 3 by 1e-2–1e-1 rad), so the 75th
# percentile of its max |e| after 1.5 s lies inside that precision mode on every joint,
# and a decade above it the residual acts only where A4 is ten times worse than it
# usually is on that joint.
GATE_FLOOR_PERCENTILE = 75.0
GATE_FLOOR_MULTIPLE = 10.0


def gate_floor_rule(max_abs_error_steady: np.ndarray, percentile: float = GATE_FLOOR_PERCENTILE,
                    multiple: float = GATE_FLOOR_MULTIPLE) -> np.ndarray:
    """(3,) gate floors [rad]: ``multiple`` × the ``percentile`` over episodes of A4's max
    |e_i| after 1.5 s, ``max_abs_error_steady`` (episodes, 3) [rad], rounded up to 2
    significant digits (a config value, not 17 digits of one sample)."""
    m = np.asarray(max_abs_error_steady, dtype=np.float64)
    if m.ndim != 2 or m.shape[1] != 3 or len(m) == 0 or not np.all(np.isfinite(m)):
        raise ValueError(f"max_abs_error_steady must be finite, of shape (episodes >= 1, 3), got shape {m.shape}")
    raw = multiple * np.percentile(m, percentile, axis=0)
    digits = 10.0 ** (np.floor(np.log10(raw)) - 1)
    return np.ceil(raw / digits) * digits


def run_suite(episodes: list[Episode], candidates: list[tuple[str, Any]], duration_s: float,
              progress: bool = True) -> dict[str, dict[str, dict]]:
    """{label: {episode name: metrics}} for every candidate on every episode."""
    from fara_gym.env import FaraAT2Env

    bar = None
    if progress:
        try:
            from tqdm.auto import tqdm
            bar = tqdm(total=len(candidates) * len(episodes), desc="evaluate", unit="episode")
        except ImportError:
            pass
    out: dict[str, dict[str, dict]] = {}
    for label, build in candidates:
        out[label] = {}
        for ep in episodes:
            env, policy = build(FaraAT2Env(**ep.options, episode_length_s=duration_s))
            try:
                out[label][ep.name] = run_episode(env, policy, ep.seed)
            finally:
                env.close()
            if bar is not None:
                bar.update()
    if bar is not None:
        bar.close()
    return out


def relative(per_episode: dict[str, dict], baseline: dict[str, dict], metric: str) -> np.ndarray:
    """(episodes, 3) candidate / baseline − 1 of ``metric`` (inf where the candidate has no
    value because it diverged and the baseline has one; 0 where both are 0)."""
    rows = []
    for name, base in baseline.items():
        c, b = np.asarray(per_episode[name][metric], float), np.asarray(base[metric], float)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(b > 0, c / b - 1.0, np.where(c > 0, np.inf, 0.0))
        diverged = per_episode[name]["terminated"] and not base["terminated"]
        r = np.where(np.isfinite(c) & ~diverged, r, np.inf)
        # No baseline value (it diverged before the window): a finite candidate is better.
        rows.append(np.where(np.isnan(b), np.where(np.isfinite(c), -1.0, 0.0), r))
    return np.array(rows)


def harm(per_episode: dict[str, dict], baseline: dict[str, dict],
         metrics: tuple[str, ...] = HARM_METRICS, tol: float = HARM_TOLERANCE) -> dict[str, Any]:
    """Fraction of episodes where the candidate is worse than the baseline by more than
    ``tol`` on any joint and metric, the worst such excess and where it happened."""
    names = list(baseline)
    rel = np.stack([relative(per_episode, baseline, m) for m in metrics])  # (metrics, episodes, 3)
    worst = rel.max(axis=(0, 2))  # (episodes,)
    harmed = worst > tol
    m, e, j = np.unravel_index(int(np.argmax(rel)), rel.shape)
    return {"fraction": float(harmed.mean()), "harmed": [n for n, h in zip(names, harmed) if h],
            "worst": float(rel.max()), "worst_at": f"{names[e]} J{j + 1} {metrics[m]}",
            "worst_per_episode": dict(zip(names, worst.tolist()))}


def summary(results: dict[str, dict[str, dict]], episodes: list[Episode],
            baseline: str = BASELINE) -> dict[str, Any]:
    """Per candidate: diverged count, median per joint of every metric over all / easy /
    hard episodes, median relative change against the baseline, and both harm tables."""
    hard = {ep.name for ep in episodes if ep.hard}
    out: dict[str, Any] = {}
    for label, per_ep in results.items():
        row: dict[str, Any] = {"diverged": sum(r["terminated"] for r in per_ep.values())}
        for group, names in (("all", list(per_ep)), ("easy", [n for n in per_ep if n not in hard]),
                             ("hard", [n for n in per_ep if n in hard])):
            if not names:
                continue
            row[group] = {m: np.nanmedian(np.array([per_ep[n][m] for n in names], float), axis=0).tolist()
                          if any(np.isfinite(per_ep[n][m]).any() for n in names) else [np.nan] * 3
                          for m in ALL_METRICS}
            if baseline in results and label != baseline:
                base = {n: results[baseline][n] for n in names}
                row[group]["relative"] = {m: np.median(relative(per_ep, base, m), axis=0).tolist()
                                          for m in ALL_METRICS}
                # The joint the baseline holds worst in each episode: where a residual has
                # something to do (elsewhere a gated residual is the baseline, ratio 1).
                rel = relative(per_ep, base, "rmse_steady")
                worst = np.argmax(np.nan_to_num(np.array([base[n]["rmse_steady"] for n in names], float),
                                                 nan=-1.0), axis=1)
                row[group]["rel_steady_worst_joint"] = float(np.median(rel[np.arange(len(names)), worst]))
        if baseline in results and label != baseline:
            row["harm"] = harm(per_ep, results[baseline])
            row["harm_all_metrics"] = harm(per_ep, results[baseline], ALL_METRICS)
        out[label] = row
    return out


def _fmt(v: Any) -> str:
    return ", ".join(f"{x:.3g}" for x in v)


def _pct(v: Any) -> str:
    return ", ".join("inf" if not np.isfinite(x) else f"{100 * x:+.1f}%" for x in v)


def markdown(report: dict[str, Any]) -> str:
    """Aggregate, harm and per-episode tables."""
    s = report["summary"]
    lines = [f"# Suite `{report['suite']}`: {len(report['episodes'])} episodes of "
             f"{report['duration_s']:g} s", "",
             "Medians over the episodes, per joint (J1, J2, J3); relative = median of "
             f"(candidate / {BASELINE} − 1) over the episodes.", ""]
    for group in ("all", "easy", "hard"):
        if not any(group in r for r in s.values()):
            continue
        lines += [f"## {group} episodes", "",
                  "| candidate | diverged | " + " | ".join(f"{LABELS[m]} [rad]" if m != "chattering"
                                                           else "chattering [N·m]" for m in ALL_METRICS)
                  + " | relative RMSE 1.5 s–end | relative max \\|e\\| |",
                  "|---|---|" + "---|" * (len(ALL_METRICS) + 2)]
        for label, r in s.items():
            if group not in r:
                continue
            rel = r[group].get("relative")
            lines.append(f"| {label} | {r['diverged']} | " + " | ".join(_fmt(r[group][m]) for m in ALL_METRICS)
                         + (f" | {_pct(rel['rmse_steady'])} | {_pct(rel['max_abs_error_steady'])} |"
                            if rel else " | — | — |"))
        lines.append("")
    lines += ["## Harm against AFxTSMC alone", "",
              f"Fraction of episodes where the candidate is worse than {BASELINE} by more than "
              f"{100 * HARM_TOLERANCE:g}% on some joint (or diverges where {BASELINE} does not).", "",
              "| candidate | harm (steady RMSE, max \\|e\\|) | worst | where | harm (all four metrics) | worst | where |",
              "|---|---|---|---|---|---|---|"]
    for label, r in s.items():
        if "harm" in r:
            h, a = r["harm"], r["harm_all_metrics"]
            lines.append(f"| {label} | {100 * h['fraction']:.0f}% | {_pct([h['worst']])} | {h['worst_at']} | "
                         f"{100 * a['fraction']:.0f}% | {_pct([a['worst']])} | {a['worst_at']} |")
    lines += ["", "## Per episode", "",
              "| episode | hard | candidate | diverged | " + " | ".join(LABELS[m] for m in ALL_METRICS) + " |",
              "|---|---|---|---|" + "---|" * len(ALL_METRICS)]
    for ep in report["episodes"]:
        for label, per_ep in report["results"].items():
            r = per_ep[ep["name"]]
            lines.append(f"| {ep['name']} | {'yes' if ep['hard'] else ''} | {label} | "
                         f"{r['termination_reason'] or ''} | " + " | ".join(_fmt(r[m]) for m in ALL_METRICS) + " |")
    return "\n".join(lines) + "\n"


def evaluate_suite(name: str, controllers: list[str], agents: list[str], out: str | Path,
                   duration_s: float = 30.0, progress: bool = True) -> dict[str, Any]:
    """Run A4 (always, the harm baseline), ``controllers`` and ``agents`` on suite ``name``;
    write evaluation.json and evaluation.md to ``out``; return the report. The folder is
    locked before any work and both files are published together, evaluation.json last
    (``fara_gym.experiments.io.staged``)."""
    from fara_gym.validation import check_output_dir

    episodes = suite(name)
    if not (duration_s > 1.5):
        raise ValueError(f"duration must be > 1.5 s (the steady-state window starts there), got {duration_s}")
    check_output_dir("--out", out)
    controllers = [BASELINE] + [c for c in controllers if c != BASELINE]
    with writing(out, "evaluation", ("evaluation.json", "evaluation.md")) as out:
        candidates = list(build_candidates(controllers, agents))
        labels = [label for label, _ in candidates]
        if len(set(labels)) != len(labels):
            raise ValueError(f"candidate labels must be unique, got {labels}")
        results = run_suite(episodes, candidates, duration_s, progress)
        from fara_gym.plants import DEFAULT_PLANT

        report = {"suite": name, "plant": DEFAULT_PLANT, "duration_s": duration_s,
                  "episodes": [{"name": e.name, "seed": e.seed, "options": e.options, "hard": e.hard}
                               for e in episodes],
                  "results": results}
        report["summary"] = summary(results, episodes)
        with staged(out, last="evaluation.json") as stage:
            write_text(stage / "evaluation.md", markdown(report))
            stage.remove.append("evaluation.png")  # a plain evaluation's figure: not this run's
            write_json(stage / "evaluation.json", {**report, "files": file_digests(stage.path, ["evaluation.md"])})
    return report
