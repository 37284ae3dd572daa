#!/usr/bin/env python
"""The RL study of docs/rl_results.md on Ray Tune, from one command.

    python scripts/rl_study.py                      # the documented grid, Ray in this process
    python scripts/rl_study.py --address auto       # on a running Ray cluster (shared --out)
    python scripts/rl_study.py --gather-only        # tables and figures from finished files

Rerunning the same command after a kill resumes: Tune restores its experiment state from
OUT/tune and every finished training run and evaluation under OUT is kept (agents/study.py).
"""

from __future__ import annotations

import argparse
import sys

from agents.study import DEFAULT_GRID, DESIGNS, gather, run_study


def _grid(designs: str | None, seeds: str | None):
    if not designs and not seeds:
        return DEFAULT_GRID
    names = designs.split(",") if designs else [d for d, _ in DEFAULT_GRID]
    default = dict(DEFAULT_GRID)
    for n in names:
        if n != "controllers" and n not in DESIGNS:
            raise ValueError(f"unknown design {n!r}; choose from controllers, {', '.join(DESIGNS)}")
    chosen = tuple(int(s) for s in seeds.split(",")) if seeds else None
    return tuple((n, (0,) if n == "controllers" else chosen or default.get(n, (0, 1, 2, 3, 4))) for n in names)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/rl_study", help="study folder (default: %(default)s)")
    p.add_argument("--address", default=None, help="Ray cluster address (default: Ray in this process)")
    p.add_argument("--cpus", type=int, default=None, help="logical CPUs of in-process Ray (default: all)")
    p.add_argument("--concurrent", type=int, default=None, help="trials at a time (default: one per CPU)")
    p.add_argument("--suite", default="test", help="evaluation suite (default: %(default)s)")
    p.add_argument("--duration", type=float, default=13.0, help="evaluation episode length [s]")
    p.add_argument("--designs", default=None, help=f"comma-separated subset of controllers,{','.join(DESIGNS)}")
    p.add_argument("--seeds", default=None, help="comma-separated seeds for every chosen design")
    p.add_argument("--gather-only", action="store_true", help="only rebuild summary.md/.json and the figure")
    args = p.parse_args(argv)
    try:
        if args.gather_only:
            print(gather(args.out, args.suite, args.duration)["markdown"])
        else:
            run_study(args.out, _grid(args.designs, args.seeds), suite_name=args.suite,
                      duration_s=args.duration, address=args.address, cpus=args.cpus,
                      concurrent=args.concurrent)
            print(f"wrote {args.out}/summary.md, summary.json, learning_curves.png")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
