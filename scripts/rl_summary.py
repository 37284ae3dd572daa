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


def summarise(path: Path) -> str:
    data = json.loads(path.read_text())
    groups: dict[str, list[dict]] = defaultdict(list)
    for name, cand in data["candidates"].items():
        design = name.rsplit("_", 1)[0] if name.rsplit("_", 1)[-1].isdigit() else name
        groups[design].append(cand)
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
        print(summarise(path))
