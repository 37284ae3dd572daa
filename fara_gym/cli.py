"""The ``fara-gym`` command line: ``reproduce`` (the main job), and more subcommands."""

from __future__ import annotations

import argparse
import os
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
    tr = sub.add_parser("train", help="train a Stable-Baselines3 agent (needs the 'rl' extra)")
    tr.add_argument("--mode", choices=("residual", "pure"), default="residual")
    tr.add_argument("--algo", choices=("sac", "td3", "ppo"), default="sac")
    tr.add_argument("--timesteps", type=_positive_int, default=30_000, help="agent steps")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--scenario", default="payload", help="paper, payload, heavy_mismatch")
    tr.add_argument("--out", required=True, help="output folder")
    tr.add_argument("--hyperparams", default=None, help="YAML file (default: agents/hyperparams/<algo>.yml)")
    tr.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a hyperparameter (dotted keys for nested ones); repeatable")
    tr.add_argument("--eval-freq", type=_positive_int, default=5000)
    tr.add_argument("--checkpoint-freq", type=_positive_int, default=5000)
    tr.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    tr.add_argument("--no-progress", action="store_true")
    tr.add_argument("--n-envs", type=_positive_int, default=None,
                    help="training envs (overrides the hyperparameters' n_envs); more than one "
                         "run as arms of one PyBullet world, the base controller batched over them")

    be = sub.add_parser("bench", help="benchmark the simulation loop (figures and ratios to the PyBullet floor)")
    be.add_argument("--out", default="bench", help="folder for bench.json and bench_batch.png")
    be.add_argument("--quick", action="store_true", help="fewer repeats, a 5 s episode")
    be.add_argument("--no-reproduce", action="store_true", help="skip timing the full reproduction")

    ev = sub.add_parser("evaluate", help="controllers and agents on the same seeded episodes")
    ev.add_argument("--scenario", default="paper")
    ev.add_argument("--controllers", default="", help="comma-separated: A1,A2,A3,A4,CT")
    ev.add_argument("--agent", action="append", default=[], help="trained agent folder; repeatable")
    ev.add_argument("--episodes", type=_positive_int, default=1)
    ev.add_argument("--duration", type=_positive_float, default=30.0, help="episode length [s]")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--initial-noise", type=float, default=0.0,
                    help="half-width of a uniform offset on q(0) [rad], drawn per seed")
    ev.add_argument("--out", default="evaluation")
    return parser


def _positive_int(text: str) -> int:
    try:
        x = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if x < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return x


def _run(args: argparse.Namespace) -> int:
    if args.command == "train":
        try:
            from agents.train import train
        except ImportError as exc:
            raise ValueError(f"training needs the 'rl' extra (pip install '.[rl]'): {exc}") from None
        out = train(args.mode, args.algo, args.timesteps, args.seed, args.out, args.scenario,
                    args.hyperparams, args.set, args.eval_freq, checkpoint_freq=args.checkpoint_freq,
                    resume=args.resume, progress_bar=not args.no_progress, n_envs=args.n_envs)
        print(f"wrote {out}/model.zip, vecnormalize.pkl, config.json")
        return 0
    if args.command == "evaluate":
        from agents.evaluate import evaluate

        names = [c.strip() for c in args.controllers.split(",") if c.strip()]
        evaluate(args.scenario, names, args.agent, args.episodes, args.out, args.duration,
                 args.seed, args.initial_noise)
        from pathlib import Path

        print((Path(args.out) / "evaluation.md").read_text())
        return 0
    return 2


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "bench":
        from fara_gym.experiments.bench import run

        run(args.out, quick=args.quick, reproduce=not args.no_reproduce)
        return 0
    if args.command in ("train", "evaluate"):
        try:
            return _run(args)
        except ValueError as exc:  # bad input: a message, no traceback
            if os.environ.get("FARA_GYM_DEBUG"):
                raise
            print(f"fara-gym {args.command}: error: {exc} (FARA_GYM_DEBUG=1 shows a traceback)",
                  file=sys.stderr)
            return 2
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
