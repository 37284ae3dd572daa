#!/usr/bin/env python
"""Summarise an RL study: mean ± spread over training seeds, per design and joint.

Reads ``<study>/eval_<scenario>/evaluation.json`` written by ``scripts/rl_study.sh`` and
groups candidates named ``<design>_<seed>``. Usage: python scripts/rl_summary.py runs/rl
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

KEYS = (("rmse_transient", "RMSE 0–1.5 s"), ("rmse_steady", "RMSE 1.5–30 s"),
        ("max_abs_error_steady", "max |e| after 1.5 s"))


def _groups(data: dict) -> dict[str, list[dict]]:
    groups: dict[str, list[dict]] = defaultdict(list)
    for name, cand in data["candidates"].items():
        design = name.rsplit("_", 1)[0] if name.rsplit("_", 1)[-1].isdigit() else name
        groups[design].append(cand)
    return groups


def _pct(x: float) -> str:
    """+12.3 %, or ×N once the ratio passes 2 (a percentage of 3e8 reads badly)."""
    return f"{x:+.3g}%" if x < 100.0 else f"×{1.0 + x / 100.0:.3g}"


def relative(data: dict, baseline: str = "A4") -> str:
    """Each design's RMSE relative to ``baseline`` on the same episode, (agent/baseline − 1)
    in %, mean [min–max] over seeds: the "within a few percent" bar needs more than the
    two digits of the absolute table."""
    if baseline not in data["candidates"]:
        return ""
    keys = KEYS[:2]
    base = {k: np.array(data["candidates"][baseline][k]["mean"], dtype=float) for k, _ in keys}
    lines = [f"Scenario `{data['scenario']}`: RMSE relative to {baseline} alone, (agent / {baseline} − 1) "
             "in % (×ratio where above 2), mean [min–max] over training seeds; negative = better than " + baseline + ".", "",
             "| design | " + " | ".join(f"{label} J{j}" for _, label in keys for j in (1, 2, 3)) + " |",
             "|---|" + "---|" * 6]
    for design, cands in _groups(data).items():
        if design == baseline:
            continue
        cells = []
        for key, _ in keys:
            rel = 100.0 * (np.array([c[key]["mean"] for c in cands], dtype=float) / base[key] - 1.0)
            for j in range(3):
                v = rel[:, j][np.isfinite(rel[:, j])]
                cells.append("n/a" if v.size == 0 else _pct(v.mean()) +
                             (f" [{_pct(v.min())}, {_pct(v.max())}]" if v.size > 1 else ""))
        lines.append(f"| {design} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def summarise(data: dict) -> str:
    groups = _groups(data)
    lines = [f"Scenario `{data['scenario']}`, one {data['duration_s']:g} s episode per agent; "
             "mean [min–max] over training seeds; diverged = episodes ended by the divergence bounds.", "",
             "| design | seeds | diverged | " + " | ".join(f"{label} J{j} [rad]" for _, label in KEYS for j in (1, 2, 3)) + " |",
             "|---|---|---|" + "---|" * 9]
    for design, cands in groups.items():
        cells = []
        for key, _ in KEYS:
            vals = np.array([c[key]["mean"] for c in cands], dtype=float)  # (seeds, 3)
            for j in range(3):
                v = vals[:, j]
                v = v[np.isfinite(v)]
                cells.append("n/a" if v.size == 0 else
                             f"{v.mean():.2g}" + (f" [{v.min():.2g}–{v.max():.2g}]" if v.size > 1 else ""))
        diverged = sum(c["terminated"] for c in cands)
        lines.append(f"| {design} | {len(cands)} | {diverged} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    study = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/rl")
    for path in sorted(study.glob("eval_*/evaluation.json")):
        data = json.loads(path.read_text())
        print(summarise(data))
        print(relative(data))
