#!/usr/bin/env python
"""The residual's per-joint gate floors from AFxTSMC alone on training-distribution episodes.

    python scripts/rl_gate_floor.py [--out runs/gate_floor] [--duration 13]

Runs A4 on the ``design`` suite (``agents/suites.py``: a fixed sample of the training
distribution, never the test suite), prints the percentiles of its max |e| after 1.5 s per
joint and the floors of ``agents.suite_eval.gate_floor_rule`` (the values in
``agents/hyperparams/sac.yml``), and writes them with the per-episode metrics to OUT.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from agents.suite_eval import GATE_FLOOR_MULTIPLE, GATE_FLOOR_PERCENTILE, gate_floor_rule, run_suite
from agents.suites import suite
from controllers import AFxTSMC
from fara_gym.experiments.io import write_json


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/gate_floor")
    p.add_argument("--duration", type=float, default=13.0, help="episode length [s] (> 1.5)")
    args = p.parse_args(argv)
    if not args.duration > 1.5:
        print(f"error: --duration must be > 1.5 s, got {args.duration:g}", file=sys.stderr)
        return 2

    episodes = suite("design")
    res = run_suite(episodes, [("A4", lambda env: (env, AFxTSMC.from_env(env)))], args.duration)["A4"]
    m = np.array([res[e.name]["max_abs_error_steady"] for e in episodes])
    for q in (50, 75, 90, 100):
        print(f"p{q:>3} of A4's max |e| after 1.5 s [rad]: " + ", ".join(f"{x:.3g}" for x in np.percentile(m, q, axis=0)))
    floors = gate_floor_rule(m)
    print(f"gate_floor = {GATE_FLOOR_MULTIPLE:g} x p{GATE_FLOOR_PERCENTILE:g}: " + ", ".join(f"{x:.2g}" for x in floors))
    write_json(f"{args.out}/gate_floor.json", {"episodes": len(episodes), "duration_s": args.duration,
                                              "gate_floor": floors.tolist(), "results": res})
    return 0


if __name__ == "__main__":
    sys.exit(main())
