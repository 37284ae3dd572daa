#!/usr/bin/env python
"""Which joint's residual costs which joint's transient? The experiment behind the
``decoupled`` residual space of docs/rl_results.md.

For each trained agent folder, replays one episode of a scenario with the agent's residual
masked per joint (all joints, joint 3 only, joints 1–2 only) and mapped to torques as the
agent was trained (``torque``) or through ``decoupled`` space (Ŵ·diag(Ŵ⁻¹)·r, the same
network), and prints each joint's RMSE relative to AFxTSMC alone on the same episode.
Writes ``coupling.json`` and ``coupling.md`` to --out.

    python scripts/rl_coupling.py runs/rl/long_0 runs/rl/long_1 --scenario paper --out runs/coupling
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from agents.evaluate import run_episode
from agents.scenarios import scenario_kwargs
from controllers import AFxTSMC
from fara_gym.env import FaraAT2Env
from fara_gym.experiments.io import script_main, staged, write_json, write_text, writing

MASKS = {"all": (1.0, 1.0, 1.0), "J3 only": (0.0, 0.0, 1.0), "J1+J2 only": (1.0, 1.0, 0.0)}


class MaskedPolicy:
    """An agent whose action a (3,) is multiplied by a fixed per-joint mask."""

    def __init__(self, policy, mask) -> None:
        self.policy, self.mask = policy, np.asarray(mask, dtype=np.float64)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        action, state = self.policy.predict(observation, state, episode_start, deterministic)
        return action * self.mask, state


def main() -> None:
    from agents.policy import AgentPolicy

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("agents", nargs="+", help="trained agent folders (residual mode)")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--duration", type=float, default=30.0, help="episode length [s]")
    ap.add_argument("--plant", default=None, help="a name of fara_gym.plants.PLANTS (default: the env's)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    kwargs = scenario_kwargs(args.scenario)
    if args.plant is not None:  # e.g. the agent's own: "as_printed" for the pretrained one
        kwargs["plant"] = args.plant
    with writing(args.out, "coupling study", ("coupling.json", "coupling.md")) as out, \
            staged(out, last="coupling.json") as stage:
        _study(args, kwargs, stage, AFxTSMC, FaraAT2Env, AgentPolicy, run_episode)


def _study(args, kwargs, stage, AFxTSMC, FaraAT2Env, AgentPolicy, run_episode) -> None:
    """The agents' residuals through each space and mask; coupling.md, then coupling.json."""
    env = FaraAT2Env(**kwargs, episode_length_s=args.duration)
    base = run_episode(env, AFxTSMC.from_env(env), 0)
    env.close()
    rows = []
    for folder in args.agents:
        agent = AgentPolicy(folder)
        if agent.config["mode"] != "residual":
            raise ValueError(f"{folder} is not a residual agent")
        for space in ("torque", "decoupled"):
            for mask_name, mask in MASKS.items():
                # The same network, its residual mapped through `space`.
                env = agent.wrap(FaraAT2Env(**kwargs, episode_length_s=args.duration), residual_space=space)
                res = run_episode(env, MaskedPolicy(agent, mask), 0)
                env.close()
                rel = {k: (100.0 * (np.asarray(res[k]) / np.asarray(base[k]) - 1.0)).tolist()
                       for k in ("rmse_transient", "rmse_steady")}
                rows.append({"agent": agent.name, "trained_space": agent.wrapper_config.residual_space,
                             "space": space, "mask": mask_name, "relative_pct": rel,
                             "rmse_transient": res["rmse_transient"], "rmse_steady": res["rmse_steady"],
                             "terminated": res["terminated"]})
                print(f"{agent.name:>14} {space:>9} {mask_name:>10}  transient "
                      + " ".join(f"{x:+6.1f}%" for x in rel["rmse_transient"]) + "   steady "
                      + " ".join(f"{x:+7.1f}%" for x in rel["rmse_steady"]), flush=True)
    write_json(stage / "coupling.json", {"scenario": args.scenario, "duration_s": args.duration,
                                       "afxtsmc": {k: base[k] for k in ("rmse_transient", "rmse_steady")},
                                       "rows": rows})
    lines = [f"Scenario `{args.scenario}`, one {args.duration:g} s episode: RMSE relative to AFxTSMC "
             "alone, (agent / A4 − 1) in %, J1, J2, J3.", "",
             "| agent | trained in | residual mapped through | residual of | RMSE 0–1.5 s | RMSE 1.5 s–end |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        cells = [", ".join(f"{x:+.1f}%" for x in r["relative_pct"][k]) for k in ("rmse_transient", "rmse_steady")]
        lines.append(f"| {r['agent']} | {r['trained_space']} | {r['space']} | {r['mask']} | {cells[0]} | {cells[1]} |")
    write_text(stage / "coupling.md", "\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(script_main("rl_coupling", main))
