"""The ``fara-gym`` command line: ``reproduce`` (the main job), and more subcommands."""

from __future__ import annotations

import argparse
import sys


def _positive_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (x > 0 and x < float("inf")):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return x


def _experiments(text: str) -> tuple[str, ...]:
    from fara_gym.experiments.reproduce import EXPERIMENTS

    names = tuple(x.strip() for x in text.split(",") if x.strip())
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"unknown experiment(s) {bad or text!r}; choose from {', '.join(EXPERIMENTS)}")
    return names


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fara-gym", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("reproduce", help="run the paper's Examples 1 and 2, write tables and figures")
    rep.add_argument("--out", default="results", help="output folder (default: %(default)s)")
    rep.add_argument("--duration", type=_positive_float, default=30.0,
                     help="episode length in simulated seconds (default: %(default)s)")
    rep.add_argument("--experiments", type=_experiments, default=("example1", "example2", "variants"),
                     help="comma-separated: example1, example2, variants (default: all)")
    rep.add_argument("--seed", type=int, default=0, help="reset seed (default: %(default)s)")
    rep.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    rep.add_argument("--force", action="store_true", help="rerun runs already finished in --out")
    rep.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "reproduce":
        if args.jobs is not None and args.jobs < 1:
            print("fara-gym reproduce: error: --jobs must be >= 1", file=sys.stderr)
            return 2
        from fara_gym.experiments.reproduce import reproduce

        results = reproduce(args.out, args.duration, args.experiments, args.seed, args.jobs,
                            args.force, figures=not args.no_figures)
        from pathlib import Path

        print((Path(args.out) / "tables.md").read_text())
        print(f"wrote {args.out}/results.json, tables.md"
              + (f", {', '.join(results.get('figures', []))}" if results.get("figures") else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
