"""Markdown tables of a reproduction, beside the paper's Tables 2 and 3."""

from __future__ import annotations

import math

# Vo et al. (2025), Table 2 (RMSE of e1 [rad]) and Table 3 (Σ|Δτ| over 0–30 s [N·m]).
PAPER_RMSE_TRANSIENT = {"A1": [5.56e-2, 1.07e-1, 4.12e-2], "A2": [6.72e-2, 1.29e-1, 4.59e-2],
                        "A3": [6.53e-2, 1.15e-1, 4.56e-2], "A4": [5.55e-2, 1.08e-1, 4.34e-2]}
PAPER_RMSE_STEADY = {"A1": [9.54e-5, 4.86e-4, 9.89e-4], "A2": [1.34e-5, 9.67e-5, 7.17e-4],
                     "A3": [5.36e-4, 7.47e-4, 7.37e-4], "A4": [1.43e-7, 9.50e-8, 1.09e-6]}
PAPER_CHATTERING = {"A1": [5.05e6, 8.61e6, 1.67e6], "A2": [4.90e6, 9.76e6, 1.86e6],
                    "A3": [1.19e3, 1.62e3, 3.16e2], "A4": [9.96e3, 4.28e3, 6.99e3]}


def _f(x: float) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3g}"


def _ratio(ours: float, paper: float) -> str:
    if ours is None or math.isnan(ours):
        return "n/a"
    return f"{ours / paper:.2g}"


def _side_by_side(title: str, methods: dict, key: str, paper: dict, unit: str) -> list[str]:
    lines = [f"### {title} [{unit}]", "",
             "| method | " + " | ".join(f"J{j} ours | J{j} paper | J{j} ratio" for j in (1, 2, 3)) + " |",
             "|---" * 10 + "|"]
    for name, m in methods.items():
        base = name.split("_")[0]
        cells = []
        for j in range(3):
            p = paper.get(base, [math.nan] * 3)[j]
            cells += [_f(m[key][j]), _f(p), _ratio(m[key][j], p)]
        note = f" (diverged at {m['simulated_s']:.2f} s)" if m.get("terminated") else ""
        lines.append(f"| {name}{note} | " + " | ".join(cells) + " |")
    return lines + [""]


def tables_markdown(results: dict) -> str:
    """All tables of a reproduction as one Markdown document (ratio = ours / paper)."""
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
            ts = ", ".join(_f(t) + ("" if ok else "*") for t, ok in zip(m["settling_time_s"], m["settled"]))
            out.append(f"| {name} | {', '.join(map(_f, m['rms_first_s']))} | "
                       f"{', '.join(map(_f, m['rms_rest']))} | {ts} |")
        out.append("")
    for section, label in (("example2", "Example 2"), ("variants", "Variants")):
        if section not in results:
            continue
        methods = results[section]["methods"] if section == "example2" else results[section]
        out += [f"## {label}", ""]
        out += _side_by_side("RMSE of e1, 0–1.5 s (Table 2)", methods, "rmse_transient",
                             PAPER_RMSE_TRANSIENT, "rad")
        out += _side_by_side("RMSE of e1, 1.5 s–end (Table 2)", methods, "rmse_steady",
                             PAPER_RMSE_STEADY, "rad")
        out += _side_by_side("Chattering Σ|Δτ| (Table 3)", methods, "chattering",
                             PAPER_CHATTERING, "N·m")
        out += ["### Peak overshoot and largest steady-state error [rad]", "",
                "| method | overshoot (J1, J2, J3) | max abs error after 1.5 s |", "|---|---|---|"]
        for name, m in methods.items():
            out.append(f"| {name} | {', '.join(map(_f, m['overshoot']))} | "
                       f"{', '.join(map(_f, m['max_abs_error_steady']))} |")
        out.append("")
    return "\n".join(out)
