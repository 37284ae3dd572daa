"""Markdown tables of a reproduction, beside the paper's Tables 2 and 3.

Numbers print with three significant digits, or with fewer where ``digits`` says so:
``reproducible_digits`` gives, for each metric and joint, the most digits at which a set of
runs (the same reproduction computed as several CPUs would) all print the same.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

# Vo et al. (2025), Table 2 (RMSE of e1 [rad]) and Table 3 (Σ|Δτ| over 0–30 s [N·m]).
PAPER_RMSE_TRANSIENT = {"A1": [5.56e-2, 1.07e-1, 4.12e-2], "A2": [6.72e-2, 1.29e-1, 4.59e-2],
                        "A3": [6.53e-2, 1.15e-1, 4.56e-2], "A4": [5.55e-2, 1.08e-1, 4.34e-2]}
PAPER_RMSE_STEADY = {"A1": [9.54e-5, 4.86e-4, 9.89e-4], "A2": [1.34e-5, 9.67e-5, 7.17e-4],
                     "A3": [5.36e-4, 7.47e-4, 7.37e-4], "A4": [1.43e-7, 9.50e-8, 1.09e-6]}
PAPER_CHATTERING = {"A1": [5.05e6, 8.61e6, 1.67e6], "A2": [4.90e6, 9.76e6, 1.86e6],
                    "A3": [1.19e3, 1.62e3, 3.16e2], "A4": [9.96e3, 4.28e3, 6.99e3]}
PAPER = {"rmse_transient": PAPER_RMSE_TRANSIENT, "rmse_steady": PAPER_RMSE_STEADY,
         "chattering": PAPER_CHATTERING}


SECTIONS = ("example1", "example2", "variants")


def _runs(section: str, block: dict) -> dict[str, dict]:
    if section == "example1":
        return {**block["observers"], "smc_tracking": block["smc_tracking"]}
    return block["methods"] if section == "example2" else block


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def metrics(results: dict) -> dict[str, list[float]]:
    """Every per-joint metric of a results.json (and, as one-element lists, the scalars such
    as ``simulated_s``), keyed ``section/run/metric``; the paper's ratio of a Table 2 or 3
    metric as ``section/run/metric/ratio``."""
    out = {}
    for section in SECTIONS:
        for run, values in _runs(section, results.get(section, {})).items():
            for key, value in values.items():
                if "wall" in key:  # not a result of the computation
                    continue
                if _number(value) or (isinstance(value, list) and value and all(map(_number, value))):
                    out[f"{section}/{run}/{key}"] = value if isinstance(value, list) else [value]
                paper = PAPER.get(key, {}).get(run.split("_")[0])
                if paper is not None:
                    out[f"{section}/{run}/{key}/ratio"] = [x / y for x, y in zip(value, paper)]
    return out


def agreeing_digits(values: Sequence[float], most: int = 3) -> int:
    """The most significant digits (1 to ``most``) at which all ``values`` print the same."""
    for d in range(most, 1, -1):
        if len({f"{v:.{d}g}" for v in values}) == 1:
            return d
    return 1


def reproducible_digits(runs: Sequence[dict]) -> dict[str, list[int]]:
    """Per ``section/run/metric`` (and ``.../ratio``) and joint, the digits at which every
    results.json of ``runs`` prints the same (see ``agreeing_digits``), at most the
    table's own (3, and 2 for a ratio)."""
    flat = [metrics(r) for r in runs]
    return {key: [agreeing_digits([m[key][j] for m in flat], 2 if key.endswith("/ratio") else 3)
                  for j in range(len(values))]
            for key, values in flat[0].items()}


def _f(x: float, d: int = 3) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{d}g}"


def _fs(xs: Sequence[float], digits: Sequence[int] | None) -> list[str]:
    return [_f(x, d) for x, d in zip(xs, digits or [3] * len(xs))]


def _ratio(ours: float, paper: float, d: int = 2) -> str:
    if ours is None or math.isnan(ours):
        return "n/a"
    return f"{ours / paper:.{d}g}"


def _side_by_side(title: str, methods: dict, key: str, paper: dict, unit: str,
                  digits: dict, section: str) -> list[str]:
    lines = [f"### {title} [{unit}]", "",
             "| method | " + " | ".join(f"J{j} ours | J{j} paper | J{j} ratio" for j in (1, 2, 3)) + " |",
             "|---" * 10 + "|"]
    for name, m in methods.items():
        base = name.split("_")[0]
        cells, ours = [], _fs(m[key], digits.get(f"{section}/{name}/{key}"))
        ratio = digits.get(f"{section}/{name}/{key}/ratio", [2, 2, 2])
        for j in range(3):
            p = paper.get(base, [math.nan] * 3)[j]
            cells += [ours[j], _f(p), _ratio(m[key][j], p, ratio[j])]
        at = _f(m["simulated_s"], digits.get(f"{section}/{name}/simulated_s", [3])[0])
        note = f" (diverged at {at} s)" if m.get("terminated") else ""
        lines.append(f"| {name}{note} | " + " | ".join(cells) + " |")
    return lines + [""]


def tables_markdown(results: dict, digits: dict[str, list[int]] | None = None) -> str:
    """All tables of a reproduction as one Markdown document (ratio = ours / paper);
    ``digits`` (from ``reproducible_digits``) lowers a number's significant digits."""
    digits = digits or {}
    out = [f"# Reproduction tables ({results['config']['duration_s']:g} s episodes, "
           f"wall time {results['wall_time_s']:.1f} s)", ""]
    if "runs_digest" in results:  # ties this file to the results.json of the same runs
        out += [f"Runs digest: `{results['runs_digest']}` (the same in results.json).", ""]
    if "example1" in results:
        band = results["config"]["settling_band_rad_s2"]
        out += ["## Example 1: observers beside a conventional SMC", "",
                f"Estimation error D̂ − D [rad/s²]; settling: first time after which "
                f"|D̂ − D| ≤ {band:g} rad/s² for the rest of the episode (* never settled: "
                f"the episode length is reported).", "",
                "| observer | RMS 0–1 s (J1, J2, J3) | RMS 1 s–end | settling time [s] |",
                "|---|---|---|---|"]
        for name, m in results["example1"]["observers"].items():
            d = {k: digits.get(f"example1/{name}/{k}") for k in ("rms_first_s", "rms_rest", "settling_time_s")}
            ts = ", ".join(t + ("" if ok else "*")
                           for t, ok in zip(_fs(m["settling_time_s"], d["settling_time_s"]), m["settled"]))
            out.append(f"| {name} | {', '.join(_fs(m['rms_first_s'], d['rms_first_s']))} | "
                       f"{', '.join(_fs(m['rms_rest'], d['rms_rest']))} | {ts} |")
        out.append("")
    for section, label in (("example2", "Example 2"), ("variants", "Variants")):
        if section not in results:
            continue
        methods = results[section]["methods"] if section == "example2" else results[section]
        out += [f"## {label}", ""]
        out += _side_by_side("RMSE of e1, 0–1.5 s (Table 2)", methods, "rmse_transient",
                             PAPER_RMSE_TRANSIENT, "rad", digits, section)
        out += _side_by_side("RMSE of e1, 1.5 s–end (Table 2)", methods, "rmse_steady",
                             PAPER_RMSE_STEADY, "rad", digits, section)
        out += _side_by_side("Chattering Σ|Δτ| (Table 3)", methods, "chattering",
                             PAPER_CHATTERING, "N·m", digits, section)
        out += ["### Peak overshoot and largest steady-state error [rad]", "",
                "| method | overshoot (J1, J2, J3) | max abs error after 1.5 s |", "|---|---|---|"]
        for name, m in methods.items():
            cols = [", ".join(_fs(m[k], digits.get(f"{section}/{name}/{k}")))
                    for k in ("overshoot", "max_abs_error_steady")]
            out.append(f"| {name} | {cols[0]} | {cols[1]} |")
        out.append("")
    return "\n".join(out)


def spread_markdown(runs: Sequence[dict]) -> str:
    """A table of how far ``runs`` (one reproduction computed as several CPUs would) differ:
    per method and joint, (max − min) / min of each Table 2 and 3 metric."""
    flat = [metrics(r) for r in runs]
    keys = ("rmse_transient", "rmse_steady", "chattering")
    lines = ["| method | RMSE 0–1.5 s (J1, J2, J3) | RMSE 1.5 s–end | chattering Σ\\|Δτ\\| |",
             "|---|---|---|---|"]
    for section in ("example2", "variants"):
        for run in _runs(section, runs[0].get(section, {})):
            cells = []
            for key in keys:
                values = [[m[f"{section}/{run}/{key}"][j] for m in flat] for j in range(3)]
                cells.append(", ".join(f"{(max(v) - min(v)) / min(v):.0e}" if max(v) > min(v) else "0"
                                       for v in values))
            lines.append(f"| {run} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
