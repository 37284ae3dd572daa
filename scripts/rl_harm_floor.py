#!/usr/bin/env python
"""How much of the harm table is AFxTSMC's own sensitivity: A4 against A4 plus a residual
too small to matter.

    python scripts/rl_harm_floor.py [--suite design | --sample N [--sample-seed S]]
                                    [--gate-open-only] [--gated-only]
                                    [--torques 1e-6,1e-3] [--joint 3]
                                    [--out runs/harm_floor] [--duration 13]

Every candidate is the shipped residual block (``agents/hyperparams/sac.yml``: its wrapper
stack on A4, the per-joint gate floors, the decoupled map, the 0.2 s filter, the residual
hidden from the observer) driven by a *constant* agent whose action is a residual torque
of ``torque`` N·m on one joint and 0 on the others — a residual no learning is involved
in, 10⁻⁷ … 10⁻⁴ of the block's authority (10 N·m per unit action). Two ways:

- ``gated``: the block as shipped, so the residual acts only where A4 itself leaves the
  gate floor after 1.5 s (everywhere else the run is A4's bit for bit): the least any agent
  of this design can do where it acts at all.
- ``ungated``: the same without the gate (from 1.5 s on): the closed loop's sensitivity to
  a constant input of that size on every episode.

Each is scored by the harm rule of the RL study (``agents.suite_eval.harm``: worse than A4
alone by more than 5 % on some joint's steady-state RMSE or max |e| after 1.5 s). A
fraction above 0 here is harm no agent caused: the bar's 5 % lies inside the variation a
negligible input produces. Writes harm_floor.json (every episode's metrics and the harm
tables) and harm_floor.md to OUT.

``--sample N`` draws N episodes of the training distribution (generator seed
``--sample-seed``) instead of a named suite: the 40 of ``design`` leave the gate floors on 9,
too few to say how often the rule fires by itself. ``--gate-open-only`` runs A4 alone first
and keeps the episodes where it leaves the shipped block's floors after 1.5 s on some joint
(the only ones a gated residual can change); ``--gated-only`` skips the ungated candidates.
The harm fraction is then given with its 95 % Wilson interval.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from agents.suite_eval import BASELINE, HARM_METRICS, HARM_TOLERANCE, harm, relative, run_suite
from agents.suites import SUITES, Episode, sample_suite, suite
from agents.train import load_hyperparams
from agents.wrappers import wrap_agent_env
from controllers import AFxTSMC
from fara_app.cli import OneLineParser
from fara_gym.env import MAX_TIME_S
from fara_gym.experiments.io import write_json, write_text
from fara_gym.validation import (ValidationError, check_choice, check_int, check_number,
                                 check_output_dir)


class ConstantAgent:
    """An agent that always outputs ``action`` (3,) — the SB3 ``predict`` interface."""

    def __init__(self, action: np.ndarray) -> None:
        self.action = np.asarray(action, dtype=np.float32)

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.broadcast_to(self.action, (len(obs), 3)).copy(), None


def shipped_block():
    """The shipped residual block's wrapper config (``sac.yml``, residual)."""
    return load_hyperparams("sac", "residual").split_env_kwargs()[1]


def candidates(torques: list[float], joint: int, config=None, gated_only: bool = False):
    """(label, build) pairs for ``run_suite``: A4, then per torque the gated and (unless
    ``gated_only``) the ungated constant residual of ``torque`` N·m on ``joint`` (1-based)."""

    config = config or shipped_block()
    ungated = dataclasses.replace(config, gate_error=None, gate_floor=0.0)
    out = [(BASELINE, lambda env: (env, AFxTSMC.from_env(env)))]
    for torque in torques:
        a = np.zeros(3)
        a[joint - 1] = torque / config.scale_vector[joint - 1]
        for name, c in (("gated", config), ("ungated", ungated))[:1 if gated_only else 2]:
            out.append((f"{name} {torque:g} N·m on J{joint}",
                        lambda env, c=c, a=a: (wrap_agent_env(env, "residual", c), ConstantAgent(a))))
    return out


def gate_open(episodes: list[Episode], a4: dict[str, dict], config=None) -> list[Episode]:
    """The episodes where A4 alone (its metrics ``a4``) leaves the block's gate floor after
    1.5 s on some joint: the only ones where a gated residual acts at all."""
    config = config or shipped_block()
    floor = np.asarray(config.to_dict()["gate_floor"], dtype=np.float64) * np.ones(3)
    return [e for e in episodes if (np.asarray(a4[e.name]["max_abs_error_steady"], float) > floor).any()]


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial fraction k/n (z: the normal 97.5 % point)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def report(results: dict, episodes) -> dict:
    """Per candidate: the harm table against A4, and the episodes where some harm metric
    differs from A4's at all (the residual acted there)."""
    base = results[BASELINE]
    out = {}
    for label, per_ep in results.items():
        if label == BASELINE:
            continue
        h = harm(per_ep, base)
        changed = [e.name for e in episodes
                   if any(per_ep[e.name][m] != base[e.name][m] for m in HARM_METRICS)]
        # The mirror image of harm: better than A4 by more than the tolerance somewhere. A
        # residual too small to help or hurt that moves episodes both ways shows variation,
        # not an effect.
        rel = np.stack([relative(per_ep, base, m) for m in HARM_METRICS])  # (metrics, episodes, 3)
        better = [n for n, b in zip(base, rel.min(axis=(0, 2)) < -HARM_TOLERANCE) if b]
        out[label] = {"harm": h, "changed": changed, "better": better,
                      "harm_among_changed": (len(h["harmed"]) / len(changed)) if changed else 0.0,
                      "harm_interval": wilson(len(h["harmed"]), len(episodes))}
    return out


def markdown(suite_name: str, summary: dict, n_episodes: int) -> str:
    lines = [f"# Harm of a negligible residual ({suite_name}: {n_episodes} episodes)", "",
             f"Harm rule: worse than A4 alone by more than {HARM_TOLERANCE:.0%} on some joint's "
             "steady-state RMSE or max |e| after 1.5 s.", "",
             "| candidate | episodes changed | harmed | better by > 5 % somewhere | harm fraction [95 % interval] | "
             "harmed / changed | worst excess (where) |",
             "|---|---|---|---|---|---|---|"]
    for label, row in summary.items():
        h = row["harm"]
        lo, hi = row["harm_interval"]
        lines.append(f"| {label} | {len(row['changed'])} | {len(h['harmed'])} | {len(row['better'])} | "
                     f"{h['fraction']:.0%} [{lo:.0%}, {hi:.0%}] | "
                     f"{row['harm_among_changed']:.0%} | {h['worst']:+.1%} ({h['worst_at']}) |")
    return "\n".join(lines) + "\n"


def parse_torques(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        raise ValidationError(f"--torques must be comma-separated numbers, got {text!r}") from None
    values = [check_number("--torques", v, 0.0, low_open=True, high=10.0) for v in values]
    # Each torque is a candidate labelled by its "%g" text: two that print alike would be
    # one label, the second run overwriting the first in the results.
    labels = [f"{v:g}" for v in values]
    for i, label in enumerate(labels):
        if label in labels[:i]:
            raise ValidationError(f"--torques lists {label} more than once (as {values[labels.index(label)]!r} "
                                  f"and {values[i]!r}), got {text!r}")
    return values


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", default=None, help=f"one of {', '.join(SUITES)} (default design)")
    p.add_argument("--sample", type=int, default=None,
                   help="N episodes of the training distribution instead of --suite, in [1, 100000]")
    p.add_argument("--sample-seed", type=int, default=23, help="the sample's generator seed, >= 0")
    p.add_argument("--gate-open-only", action="store_true",
                   help="run the candidates only where A4 alone leaves the gate floors")
    p.add_argument("--gated-only", action="store_true", help="skip the ungated candidates")
    p.add_argument("--torques", default="1e-6,1e-3", help="residual torques [N·m], in (0, 10]")
    p.add_argument("--joint", type=int, default=3, help="the joint the residual acts on (1-3)")
    p.add_argument("--out", default="runs/harm_floor")
    p.add_argument("--duration", type=float, default=13.0, help="episode length [s], in (1.5, 1e5]")
    args = p.parse_args(argv)
    try:
        if args.sample is not None and args.suite is not None:
            raise ValidationError(f"--sample and --suite are exclusive, got --sample {args.sample} "
                                  f"and --suite {args.suite!r}")
        if args.sample is None:
            check_choice("--suite", args.suite or "design", tuple(SUITES))
        else:
            check_int("--sample", args.sample, 1, 100_000)
        check_int("--sample-seed", args.sample_seed, 0)
        torques = parse_torques(args.torques)
        joint = check_int("--joint", args.joint, 1, 3)
        # The env's own bound on episode_length_s (else its ValueError after the run started).
        duration = check_number("--duration", args.duration, 1.5, MAX_TIME_S, low_open=True)
        check_output_dir("--out", args.out)  # the results are written after every episode ran
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.sample is None:
        name, drawn = args.suite or "design", suite(args.suite or "design")
    else:
        name, drawn = f"sample of {args.sample} (seed {args.sample_seed})", sample_suite(args.sample, args.sample_seed)
    cands = candidates(torques, joint, gated_only=args.gated_only)
    episodes, a4 = drawn, None
    if args.gate_open_only:
        a4 = run_suite(drawn, cands[:1], duration)[BASELINE]
        episodes = gate_open(drawn, a4)
        name += f", the {len(episodes)} where A4 leaves the gate floors"
    results = run_suite(episodes, cands if a4 is None else cands[1:], duration)
    if a4 is not None:
        results = {BASELINE: {e.name: a4[e.name] for e in episodes}, **results}
    # No episode left (A4 inside the floors on every drawn one): nothing to score.
    summary = report(results, episodes) if episodes else {}
    write_json(f"{args.out}/harm_floor.json", {
        "suite": name, "duration_s": duration, "joint": joint, "torques": torques,
        "drawn": len(drawn), "gate_open_only": args.gate_open_only,
        "episodes": [{"name": e.name, "seed": e.seed, "options": e.options, "hard": e.hard} for e in episodes],
        "results": results, "summary": summary})
    text = markdown(name if args.sample is not None else f"{name} suite", summary, len(episodes))
    write_text(f"{args.out}/harm_floor.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
