#!/usr/bin/env python
"""Replay trained residual agents with other gate settings on a suite (no training).

    python scripts/rl_gate_replay.py runs/rl_study/runs/residual_0/budget_20000 \
        --suite train --variant 'x10={"gate_floor": [1.2e-4, 4.6e-4, 5.9e-4], "gate_error": 5.9e-4}'

Each ``--variant NAME=JSON`` replaces fields of the agent's ``ResidualConfig`` (the same
network, mapped through another gate). Prints, per agent and variant, the harm fraction,
the harmed episodes and the hard half's median change on A4's worst joint; writes
``replay.json`` to --out. docs/rl_results.md uses it on the ``train`` suite only: the
iteration the issue allows (training-distribution episodes, never the test suite).
"""

from __future__ import annotations

import argparse
import json
import sys

from agents.policy import AgentPolicy
from agents.suite_eval import BASELINE, run_suite, summary
from agents.suites import suite
from controllers import AFxTSMC
from fara_gym.experiments.io import write_json


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("agents", nargs="+")
    p.add_argument("--suite", default="train")
    p.add_argument("--duration", type=float, default=13.0)
    p.add_argument("--variant", action="append", default=[], help="NAME=JSON of ResidualConfig fields")
    p.add_argument("--out", default="runs/gate_replay")
    args = p.parse_args(argv)
    try:
        episodes = suite(args.suite)
        variants = {"as trained": {}}
        for v in args.variant:
            name, _, text = v.partition("=")
            variants[name] = json.loads(text)
    except (ValueError, json.JSONDecodeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    cands = [(BASELINE, lambda env: (env, AFxTSMC.from_env(env)))]
    for folder in args.agents:
        agent = AgentPolicy(folder)
        for name, changes in variants.items():
            cands.append((f"{folder} [{name}]", lambda env, a=agent, c=changes: (a.wrap(env, **c), a)))
    res = run_suite(episodes, cands, args.duration, progress=False)
    s = summary(res, episodes)
    for label, r in s.items():
        if label == BASELINE:
            continue
        h = r["harm"]
        hard = r.get("hard", {}).get("rel_steady_worst_joint", float("nan"))
        print(f"{label}: harm {100 * h['fraction']:.0f}% {h['harmed']} worst {100 * h['worst']:+.0f}% "
              f"({h['worst_at']}); hard rel. {100 * hard:+.0f}%")
    write_json(f"{args.out}/replay.json", {"suite": args.suite, "variants": variants, "results": res})
    return 0


if __name__ == "__main__":
    sys.exit(main())
