"""The ``fara-gym`` command line: ``reproduce`` (the main job), and more subcommands."""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import re
import sys
from pathlib import Path
from typing import Any, Callable, NoReturn

DESCRIPTION = ("fara-gym: the FARA-AT2 arm of Vo et al. (2025) as a Gymnasium env; reproduce the "
               "paper, train and evaluate RL agents, benchmark.")


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line on stderr and exit status 2, like
    every other bad input of the CLI (subparsers inherit it through ``parser_class``)."""

    def error(self, message: str) -> NoReturn:
        m = re.match(r"argument ([^:]+): (.*)", message, flags=re.S)
        if m:  # "argument --duration: --duration must be ..." → "--duration must be ..."
            flag, rest = m.group(1).split("/")[0], m.group(2)
            message = rest if rest.startswith(flag + " ") else f"{flag}: {rest}"
        line = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {line}\n")


def _flag(kind: type, check: Callable[[Any], Any]) -> Callable[[str], Any]:
    """An argparse ``type``: ``text`` read as ``kind`` (int or float), then ``check`` from
    ``fara_gym.validation`` — the same check, range and message as the Python API. Text
    that is not a number reaches ``check`` as it is, so its message gives the range too."""

    def parse(text: str) -> Any:
        try:
            value: Any = kind(text)
        except ValueError:
            value = text
        try:
            return check(value)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = kind.__name__
    return parse


def _check_duration_reproduce(x: Any) -> float:
    from fara_app.reproduce import MAX_DURATION_S, MIN_DURATION_S
    from fara_gym.validation import check_number

    return check_number("--duration", x, MIN_DURATION_S, MAX_DURATION_S)


def _check_duration_evaluate(x: Any) -> float:
    from fara_gym.env import MAX_TIME_S
    from fara_gym.validation import check_number

    return check_number("--duration", x, 0.0, MAX_TIME_S, low_open=True)


def _int_check(flag: str, low: int, high: int | None = None) -> Callable[[Any], int]:
    from fara_gym.validation import check_int

    return lambda x: check_int(flag, x, low, high)


def _seed_check(x: Any) -> int:
    from fara_gym.validation import check_seed

    return check_seed("--seed", x)


def _jobs_check(x: Any) -> int:
    from fara_app.reproduce import MAX_JOBS

    return _int_check("--jobs", 1, MAX_JOBS)(x)


def _n_envs_check(x: Any) -> int:
    from agents.config import MAX_N_ENVS

    return _int_check("--n-envs", 1, MAX_N_ENVS)(x)


def _initial_noise_check(x: Any) -> float:
    from fara_gym.validation import check_number

    return check_number("--initial-noise", x, 0.0, math.pi)


def _experiments(text: str) -> tuple[str, ...]:
    from fara_app.reproduce import EXPERIMENTS
    from fara_gym.validation import check_unique

    names = tuple(x.strip() for x in text.split(",") if x.strip())
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"unknown experiment(s) {bad or text!r}; choose from {', '.join(EXPERIMENTS)}")
    try:
        return tuple(check_unique("--experiments", names))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> OneLineParser:
    from fara_gym import __version__

    # Plain text, not the module docstring: argparse prints RST markup as it is.
    parser = OneLineParser(prog="fara-gym", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback of any error (also: FARA_GYM_DEBUG=1)")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    parser.commands = sub.choices  # the subcommands' parsers, by name
    seed = _flag(int, _seed_check)
    for add in (_add_reproduce, _add_train, _add_bench, _add_evaluate):
        add(sub, seed)
    return parser


def _add_reproduce(sub: Any, seed: Callable[[str], int]) -> None:
    rep = sub.add_parser("reproduce", help="run the paper's Examples 1 and 2, write tables and figures")
    rep.add_argument("--out", default="results", help="output folder (default: %(default)s)")
    rep.add_argument("--duration", type=_flag(float, _check_duration_reproduce), default=30.0,
                     help="episode length in simulated seconds (default: %(default)s)")
    rep.add_argument("--experiments", type=_experiments, default=("example1", "example2", "variants"),
                     help="comma-separated: example1, example2, variants (default: all)")
    rep.add_argument("--seed", type=seed, default=0, help="reset seed (default: %(default)s)")
    rep.add_argument("--jobs", type=_flag(int, _jobs_check), default=None, help="worker processes (default: all cores)")
    rep.add_argument("--force", action="store_true", help="rerun runs already finished in --out")
    rep.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    rep.add_argument("--plant", default=None, help="plant reading, e.g. as_printed (default: the env's)")


def _add_train(sub: Any, seed: Callable[[str], int]) -> None:
    from agents.config import ALGOS, MODES  # defined once there (no SB3 import)

    tr = sub.add_parser("train", help="train a Stable-Baselines3 agent (needs the 'rl' extra)")
    tr.add_argument("--mode", choices=tuple(MODES), default="residual")
    tr.add_argument("--algo", choices=ALGOS, default="sac")
    tr.add_argument("--timesteps", type=_flag(int, _int_check("--timesteps", 1)), default=None,
                    help="the run's total agent steps (default: the file's n_timesteps). With "
                         "--resume, training continues up to this total (at least the "
                         "checkpoint's); a folder that already has it is reported and left "
                         "unchanged")
    tr.add_argument("--seed", type=seed, default=0)
    tr.add_argument("--scenario", default=None,
                    help="paper, payload, heavy_mismatch or a mix such as paper+payload "
                         "(default: the file's env_kwargs.scenario)")
    tr.add_argument("--out", required=True, help="output folder")
    tr.add_argument("--hyperparams", default=None,
                    help="RL-Zoo format YAML file (default: agents/hyperparams/<algo>.yml)")
    tr.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a hyperparameter (dotted keys for nested ones, e.g. "
                         "env_kwargs.scale=20); repeatable")
    tr.add_argument("--eval-freq", type=_flag(int, _int_check("--eval-freq", 1)), default=5000)
    tr.add_argument("--checkpoint-freq", type=_flag(int, _int_check("--checkpoint-freq", 1)),
                    default=5000)
    tr.add_argument("--resume", action="store_true",
                    help="continue from the newest complete checkpoint in --out, or from its "
                         "model.zip if the run was shorter than --checkpoint-freq (same mode, "
                         "algo, scenario, seed and hyperparameters, or it refuses)")
    tr.add_argument("--no-progress", action="store_true")
    tr.add_argument("--n-envs", type=_flag(int, _n_envs_check), default=None,
                    help="training envs (overrides the hyperparameters' n_envs); more than one "
                         "run as arms of one PyBullet world, the base controller batched over them")


def _add_bench(sub: Any, seed: Callable[[str], int]) -> None:
    be = sub.add_parser("bench", help="benchmark the simulation loop (figures and ratios to the PyBullet floor)")
    be.add_argument("--out", default="bench", help="folder for bench.json and bench_batch.png")
    be.add_argument("--quick", action="store_true", help="fewer repeats, a 5 s episode")
    be.add_argument("--no-reproduce", action="store_true", help="skip timing the full reproduction")


def _add_evaluate(sub: Any, seed: Callable[[str], int]) -> None:
    ev = sub.add_parser("evaluate", help="controllers and agents on the same seeded episodes")
    ev.add_argument("--scenario", default="paper")
    ev.add_argument("--controllers", default="", help="comma-separated: A1,A2,A3,A4,CT")
    ev.add_argument("--agent", action="append", default=[], help="trained agent folder; repeatable")
    ev.add_argument("--episodes", type=_flag(int, _int_check("--episodes", 1, 10_000)), default=1)
    ev.add_argument("--duration", type=_flag(float, _check_duration_evaluate), default=30.0,
                    help="episode length [s]")
    ev.add_argument("--seed", type=seed, default=0)
    ev.add_argument("--initial-noise", type=_flag(float, _initial_noise_check), default=0.0,
                    help="half-width of a uniform offset on q(0) [rad], drawn per seed")
    ev.add_argument("--env-kwargs", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                    help="FaraAT2-v0 options on top of the scenario (e.g. payload_mass=5 "
                         "reference=random), validated like the env's")
    ev.add_argument("--video", action="store_true",
                    help="write videos/<candidate>.mp4 of each candidate's first episode, in real "
                         "time (needs the 'video' extra)")
    ev.add_argument("--suite", default=None,
                    help="a named episode suite (test, fresh, train, design, paper) instead of --scenario/--episodes: "
                         "per-episode, aggregate and harm tables (agents/suite_eval.py)")
    ev.add_argument("--out", default="evaluation")
    ev.add_argument("--plant", default=None, help="plant reading, e.g. as_printed (default: the env's)")


# Which extra brings which top-level module, for "install the X extra" messages.
EXTRA_OF_MODULE = {
    "stable_baselines3": "rl", "torch": "rl", "yaml": "rl", "tensorboard": "rl", "rich": "rl",
    "matplotlib": "repro", "tqdm": "repro", "numba": "fast", "moviepy": "video",
}
# What each command needs before it starts (checked without importing anything heavy).
NEEDS = {"train": ("rl", ("stable_baselines3", "torch", "yaml")),
         "evaluate_agent": ("rl", ("stable_baselines3", "torch", "yaml")),
         "evaluate_video": ("video", ("moviepy",)),
         # --env-kwargs values are read as YAML (numbers, booleans, lists), as the
         # hyperparameter files' env_kwargs are.
         "evaluate_env_kwargs": ("rl", ("yaml",))}


class UsageError(ValueError):
    """Bad input found before any work: printed as one line, exit status 2."""


def missing_extra(extra: str, modules: tuple[str, ...]) -> None:
    """Raise ``UsageError`` naming the extra if any of ``modules`` is not importable."""
    absent = [m for m in modules if importlib.util.find_spec(m) is None]
    if absent:
        raise UsageError(f"this command needs the '{extra}' extra ({', '.join(absent)} not "
                         f"installed): pip install 'fara-gym[{extra}]'")


def check_output_dir(option: str, path: str) -> None:
    """Refuse an output folder that cannot be written, before any work, creating nothing
    (``fara_gym.validation.check_output_dir``, the one check every command uses)."""
    from fara_gym.validation import check_output_dir as check

    check(option, path)


def check_input_path(option: str, path: str, kind: str = "file") -> None:
    """Refuse a missing input file or folder before any work."""
    p = Path(path).expanduser()
    ok = p.is_file() if kind == "file" else p.is_dir()
    if not ok:
        raise UsageError(f"{option} {path!r} is not an existing {kind}")


def _preflight(args: argparse.Namespace) -> None:
    """Every check that can be made before a command starts working."""
    if getattr(args, "plant", None) is not None:
        from fara_gym.plants import PLANTS

        if args.plant not in PLANTS:
            raise UsageError(f"--plant must be one of {tuple(PLANTS)}, got {args.plant!r}")
    check_output_dir("--out", args.out)
    if args.command == "train":
        missing_extra(*NEEDS["train"])
        if args.hyperparams is not None:
            check_input_path("--hyperparams", args.hyperparams)
    if args.command == "evaluate":
        if args.suite is not None:
            from agents.suites import SUITES

            if args.suite not in SUITES:
                raise UsageError(f"--suite must be one of {', '.join(SUITES)}, got {args.suite!r}")
            if args.duration <= 1.5:
                raise UsageError(f"--duration must be > 1.5 s with --suite (the steady-state window), "
                                 f"got {args.duration:g}")
            # A suite fixes every episode's options and seed, on the default plant: these
            # options (at their parser defaults otherwise) would be ignored, not applied.
            ignored = [f"{name} {value!r}" for name, value, default in (
                ("--scenario", args.scenario, "paper"), ("--episodes", args.episodes, 1),
                ("--seed", args.seed, 0), ("--initial-noise", args.initial_noise, 0.0),
                ("--env-kwargs", args.env_kwargs, []), ("--video", args.video, False),
                ("--plant", args.plant, None)) if value != default]
            if ignored:
                raise UsageError(f"{', '.join(ignored)}: not used with --suite (a suite fixes each "
                                 f"episode's options and seed, on the default plant)")
        for folder in args.agent:
            check_input_path("--agent", folder, kind="folder")
        if args.agent:
            missing_extra(*NEEDS["evaluate_agent"])
        if args.video:
            missing_extra(*NEEDS["evaluate_video"])
        if args.env_kwargs:
            missing_extra(*NEEDS["evaluate_env_kwargs"])


def _run(args: argparse.Namespace) -> int:
    if args.command == "bench":
        from fara_app.bench import run

        run(args.out, quick=args.quick, reproduce=not args.no_reproduce)
        return 0
    if args.command == "train":
        from agents.train import train

        out = train(args.mode, args.algo, args.timesteps, args.seed, args.out, args.scenario,
                    args.hyperparams, args.set, args.eval_freq, checkpoint_freq=args.checkpoint_freq,
                    resume=args.resume, progress_bar=not args.no_progress, n_envs=args.n_envs)
        if out is not None:
            print(f"wrote {out}/model.zip, vecnormalize.pkl, config.json")
        return 0
    if args.command == "evaluate":
        from agents.evaluate import evaluate, parse_env_kwargs

        names = [c.strip() for c in args.controllers.split(",") if c.strip()]
        if args.suite is not None:
            from agents.suite_eval import evaluate_suite

            evaluate_suite(args.suite, names, args.agent, args.out, args.duration)
            print((Path(args.out) / "evaluation.md").read_text())
            return 0
        evaluate(args.scenario, names, args.agent, args.episodes, args.out, args.duration,
                 args.seed, args.initial_noise, env_kwargs=parse_env_kwargs(args.env_kwargs),
                 video=args.video, plant=args.plant)
        print((Path(args.out) / "evaluation.md").read_text())
        return 0
    if args.command == "reproduce":
        from fara_app.reproduce import reproduce

        from fara_gym.plants import DEFAULT_PLANT

        results = reproduce(args.out, args.duration, args.experiments, args.seed, args.jobs,
                            args.force, figures=not args.no_figures,
                            plant=args.plant or DEFAULT_PLANT)
        print((Path(args.out) / "tables.md").read_text())
        print(f"wrote {args.out}/results.json, tables.md"
              + (f", {', '.join(results.get('figures', []))}" if results.get("figures") else ""))
        return 0
    raise AssertionError(f"unhandled command {args.command!r}")  # argparse restricts it


def _error_line(exc: BaseException) -> str | None:
    """The one-line message for an expected failure, or None for a bug (traceback)."""
    if isinstance(exc, ModuleNotFoundError) and exc.name:
        top = exc.name.split(".")[0]
        extra = EXTRA_OF_MODULE.get(top)
        if extra is not None:
            return (f"this command needs the '{extra}' extra ({top} not installed): "
                    f"pip install 'fara-gym[{extra}]'")
        return None
    if isinstance(exc, ValueError):
        return str(exc)
    if isinstance(exc, OSError) and exc.filename is not None:
        return f"{exc.strerror or exc}: {exc.filename}"
    return None


def main(argv: list[str] | None = None) -> int:
    """Run one command; expected failures print one line to stderr and return 2.

    Bad input (``ValueError``), a missing optional extra and file-system errors on a named
    path are expected and print ``fara-gym CMD: error: ...``; anything else is a bug and
    keeps its traceback. ``--debug`` (or ``FARA_GYM_DEBUG=1``) shows the traceback always.
    """
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:  # named by the subcommand's parser, as its other errors are
            parser.commands[args.command].error(f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:  # a parser error (its one line is printed), --help, --version
        return exc.code if isinstance(exc.code, int) else 0 if exc.code is None else 2
    debug = args.debug or bool(os.environ.get("FARA_GYM_DEBUG"))
    try:
        _preflight(args)
        return _run(args)
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"fara-gym {args.command}: interrupted (finished runs are kept)", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - sorted into expected and bug below
        line = _error_line(exc)
        if debug or line is None:
            raise
        print(f"fara-gym {args.command}: error: {line}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
