#!/usr/bin/env python
"""Which minus signs did the extraction lose? Rank discrete readings by the paper's Table 2.

One command (``python scripts/plant_identification.py [--out DIR] [--jobs 2]``) writes
``DIR/plant_identification.json``, ``.csv`` (every reading scored) and ``.png``, and
prints the Markdown tables of ``docs/plant_identification.md``.

A reading (``fara_gym.plants.PlantReading``) is a sign for every character the
extraction could have lost: the CoM coordinates (x, y, z of each link), the entries of
p(0), the leading sign and the constant's operator of each reference, and the sign of
each disturbance term. Nothing continuous is fitted: every reading uses the printed
magnitudes and Table 1's gains.

Score (lower is better): the RMS over numbers of ln(ours / paper).
- Stage 1-3 use the 12 transient numbers (RMSE of e1 over 0–1.5 s, A1–A4 × 3 joints),
  1.5 s of simulation per method: they depend on the initial error and the arm, hardly
  on the free parameters the paper omits.
  1. every single flip from the printed reading;
  2. coordinate descent: from the best so far, evaluate every single flip, take the best
     improvement, repeat until none improves (each pass ~27 readings);
  3. exhaustive over the characters that matter at the optimum (those whose single flip
     moves the score by more than ``--matter``), to catch interactions the descent misses.
- Stage 4 runs the full 30 s for the top readings: the 12 steady-state numbers, Table 3,
  and the paper's qualitative claims (|D| within κ = 18 after 1.5 s for A1/A2, |Ḋ| within
  π3 = 22, Observer 3 settles, A4 ≥ 100× below A1–A3 on every joint).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np

import controllers
from fara_app.report import PAPER_CHATTERING, PAPER_RMSE_STEADY, PAPER_RMSE_TRANSIENT
from fara_gym.env import FaraAT2Env
from fara_gym.experiments.metrics import chattering, observer_metrics, rmse, tracking_metrics
from fara_gym.experiments.rollout import rollout
from fara_gym.plants import ALL_FLIPS, AS_PRINTED, DEFAULT_PLANT, PLANTS, PlantReading

METHODS = ("A1", "A2", "A3", "A4")
PAPER_TR = np.array([PAPER_RMSE_TRANSIENT[m] for m in METHODS])  # (4, 3) rad
PAPER_SS = np.array([PAPER_RMSE_STEADY[m] for m in METHODS])
PAPER_CH = np.array([PAPER_CHATTERING[m] for m in METHODS])
KAPPA = 18.0  # rad/s²: A1/A2's switching gain, what |D| must stay below
PI3 = 22.0  # rad/s³: Observer 3's π3, what |Ḋ| must stay below
SETTLE_BAND = 0.5  # rad/s², the reproduction's settling band
TASK_FLIPS = tuple(f for f in ALL_FLIPS if f.startswith(("p0", "ref")))
# CoM y is 0.001–2.9 mm against 5–157 mm for x and z: stage 1 shows its flips move nothing.
PLANT_FLIPS = tuple(f for f in ALL_FLIPS if f.startswith("dist") or f[:3] == "com" and f[-1] != "y")
# The study (stages 1-5, docs/plant_identification/) ran with A4's ρ_res = 1e-3, the default
# before the sweep that comes after the plant choice; pinned so the command reproduces it.
STUDY_RHO_RES = 1e-3
TIE = 0.01  # transient-score differences below this are not resolved (see stage 3)


def log_error(ours: np.ndarray, paper: np.ndarray) -> float:
    """RMS of ln(ours/paper) over the entries; inf if any entry is not finite or ≤ 0."""
    ours = np.asarray(ours, dtype=float)
    if not np.all(np.isfinite(ours)) or np.any(ours <= 0):
        return math.inf
    return float(np.sqrt(np.mean(np.log(ours / paper) ** 2)))


def reading(flips: tuple[str, ...]) -> PlantReading:
    return AS_PRINTED.with_flips(tuple(sorted(flips)), name="+".join(sorted(flips)) or "as_printed")


def _run(flips: tuple[str, ...], method: str, duration: float, extra: dict | None = None):
    env = FaraAT2Env(plant=reading(flips))
    try:
        if method == "SMC":
            policy = controllers.ConventionalSMC.from_env(
                env, config=controllers.SMCConfig(**(extra or {})))
            internals = ("d_hat_observer1", "d_hat_observer2", "d_hat_observer3")
        else:
            cls = controllers.METHODS[method]
            if method == "A4" and not extra:
                extra = {"rho_res": STUDY_RHO_RES}
            cfg = None if not extra else cls.config_class(**extra)
            policy = cls.from_env(env, config=cfg)
            internals = ("gain",) if method == "A4" else ()
        return rollout(env, policy, duration, seed=0, internals=internals)
    finally:
        env.close()


def transient(flips: tuple[str, ...]) -> list[list[float]]:
    """RMSE of e1 over 0–1.5 s (4, 3) [rad] for A1–A4 on this reading."""

    out = []
    for m in METHODS:
        tr = _run(flips, m, 1.5)
        out.append(rmse(tr["e"], tr["t"] < 1.5).tolist() if not tr["terminated"] else [math.nan] * 3)
    return out


def steady(flips: tuple[str, ...]) -> dict:
    """30 s of A1–A4 on this reading: Table 2 and 3 per method."""

    out = {}
    for m in METHODS:
        tr = _run(flips, m, 30.0)
        met = tracking_metrics(tr["t"], tr["e"], tr["u"])
        out[m] = {k: met[k] for k in ("rmse_transient", "rmse_steady", "chattering")}
        out[m]["terminated"] = tr["terminated"]
    return out


def full(flips: tuple[str, ...]) -> dict:
    """30 s of A1–A4 and Example 1 on this reading: Table 2, 3 and the qualitative claims."""

    rec: dict = {"methods": {}}
    for m in METHODS:
        tr = _run(flips, m, 30.0)
        met = tracking_metrics(tr["t"], tr["e"], tr["u"])
        met["terminated"] = tr["terminated"]
        late = tr["t"][:-1] >= 1.5
        met["max_abs_D_after_1_5s"] = np.max(np.abs(tr["d"][late]), axis=0).tolist()
        rec["methods"][m] = met
    tr = _run(flips, "SMC", 30.0)
    t, d = tr["t"][:-2], tr["d"][:-1]
    rec["observers"] = {o: observer_metrics(t, tr[f"d_hat_{o}"][1:], d, SETTLE_BAND)
                        for o in ("observer1", "observer2", "observer3")}
    late = tr["t"][:-1] >= 1.0
    rec["max_abs_D_after_1s"] = np.max(np.abs(tr["d"][late]), axis=0).tolist()
    dd = np.diff(tr["d"], axis=0) / 0.001
    rec["max_abs_Ddot_after_1s"] = np.max(np.abs(dd[late[1:]]), axis=0).tolist()
    return rec


def claims(rec: dict) -> dict:
    """The paper's qualitative claims, each True/False on this reading."""
    ss = np.array([rec["methods"][m]["rmse_steady"] for m in METHODS])
    ch = np.array([rec["methods"][m]["chattering"] for m in METHODS])
    d12 = np.maximum(rec["methods"]["A1"]["max_abs_D_after_1_5s"], rec["methods"]["A2"]["max_abs_D_after_1_5s"])
    return {
        "D_within_kappa_A1_A2": bool(np.all(d12 < KAPPA)),
        "Ddot_within_pi3": bool(np.all(np.asarray(rec["max_abs_Ddot_after_1s"]) < PI3)),
        "observer3_settles": bool(all(rec["observers"]["observer3"]["settled"])),
        "A4_100x_below_A1_A3": bool(np.all(ss[3] * 100 <= ss[:3].min(axis=0))),
        "A4_steady_le_1e-6": bool(np.all(ss[3] <= 1e-6)),
        "A1_A2_chatter_100x_A4": bool(np.all(ch[:2].min(axis=0) >= 100 * ch[3])),
    }


# rad, the sweep of the issue: 1e-3 down to 1e-9 on the 1-2-5 series (19 values). The first
# sweep used the seven decades only; the rule's optimum lay between two of them (1e-6 passed
# the chattering bound, 1e-7 did not), so the grid was refined; the rule was not changed.
RHO_RES = (1e-3,) + tuple(float(f"{m}e{e}") for e in range(-4, -10, -1) for m in (5, 2, 1))
RHO_RES_DECADES = tuple(float(f"1e{e}") for e in range(-3, -10, -1))  # the first sweep's grid
REACHING = ("saturation", "sign")  # Example 1's base SMC: the two laws compared


def rho_res_run(args: tuple) -> dict:
    """A4 for 30 s with ``rho_res``: Table 2/3 numbers and θ̂ (max over joints) over time."""
    flips, rho = args

    tr = _run(flips, "A4", 30.0, extra={"rho_res": rho})
    met = tracking_metrics(tr["t"], tr["e"], tr["u"])
    theta = {f"{t:g}": float(np.max(tr["gain"][int(t / 0.001) - 1])) for t in (1, 2, 5, 10, 20, 30)}
    return {"rho_res": rho, "rmse_steady": met["rmse_steady"], "rmse_transient": met["rmse_transient"],
            "chattering": met["chattering"], "theta_max_at": theta, "terminated": tr["terminated"]}


def reaching_run(args: tuple) -> dict:
    """Example 1 with the base SMC's reaching law ``law``: the observers' numbers."""
    flips, law = args

    tr = _run(flips, "SMC", 30.0, extra={"reaching": law})
    t, d = tr["t"][:-2], tr["d"][:-1]
    return {"reaching": law, "chattering": chattering(tr["u"]).tolist(),
            "observers": {o: observer_metrics(t, tr[f"d_hat_{o}"][1:], d, SETTLE_BAND)
                          for o in ("observer1", "observer2", "observer3")}}


def choose_rho_res(rows: list[dict]) -> float:
    """The rule: the lowest worst-joint steady-state RMSE relative to the paper's A4 whose
    chattering stays within 2x of the paper's Table 3 on every joint."""
    ok = [r for r in rows if not r["terminated"]
          and np.all(np.asarray(r["chattering"]) <= 2.0 * PAPER_CH[3])]
    pool = ok or rows
    return min(pool, key=lambda r: float(np.max(np.asarray(r["rmse_steady"]) / PAPER_SS[3])))["rho_res"]


def sensitivity(pool: "Pool", flips: tuple[str, ...]) -> dict:
    rows = pool.map_args(rho_res_run, [(flips, r) for r in RHO_RES], "ρ_res sweep")
    laws = pool.map_args(reaching_run, [(flips, law) for law in REACHING], "base SMC laws")
    return {"flips": list(flips), "rho_res": rows, "rho_res_chosen": choose_rho_res(rows),
            "reaching": laws}


def adopted_reading(task: tuple[str, ...], start_score: float, path: list[dict]) -> tuple[str, ...]:
    """The default by the study's resolution rule: the stage-4 descent path up to its first
    step that gains less than TIE (a tie: the rule then prefers fewer flips)."""
    flips, prev = list(task), start_score
    for step in path:
        if prev - step["score"] < TIE:
            break
        flips.append(step["flip"])
        prev = step["score"]
    return tuple(sorted(flips))


class Pool:
    """A process pool with a progress bar and a cache keyed by the flip set."""

    def __init__(self, jobs: int) -> None:
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        self.pool = ProcessPoolExecutor(jobs, mp_context=ctx)
        self.cache: dict[tuple[str, ...], list] = {}

    def close(self) -> None:
        self.pool.shutdown(wait=True)

    def map(self, fn, keys: list[tuple[str, ...]], desc: str) -> list:
        from tqdm.auto import tqdm

        keys = [tuple(sorted(k)) for k in keys]
        todo = list(dict.fromkeys(k for k in keys if (fn.__name__, k) not in self.cache))
        with tqdm(total=len(todo), desc=desc, unit="reading", file=sys.stderr) as bar:
            for k, v in zip(todo, self.pool.map(fn, todo)):
                self.cache[(fn.__name__, k)] = v
                bar.update()
        return [self.cache[(fn.__name__, k)] for k in keys]

    def map_args(self, fn, args: list[tuple], desc: str) -> list:
        """Uncached map with a progress bar."""
        from tqdm.auto import tqdm

        out = []
        with tqdm(total=len(args), desc=desc, unit="run", file=sys.stderr) as bar:
            for v in self.pool.map(fn, args):
                out.append(v)
                bar.update()
        return out


def toggle(flips: tuple[str, ...], f: str) -> tuple[str, ...]:
    s = set(flips) ^ {f}
    return tuple(sorted(s))


def coordinate_descent(scores_of: Callable[[list[tuple[str, ...]], str], list[float]],
                       start: tuple[str, ...], start_score: float, flips: tuple[str, ...],
                       label: str) -> tuple[tuple[str, ...], float, list[dict], dict[str, float]]:
    """Greedy descent over single flips (stages 2 and 4; lower score is better).

    From ``start`` (score ``start_score``), score every single flip of ``flips``
    (``scores_of(readings, progress_label)`` -> one score per reading, in order), move to
    the best one if it improves by more than 1e-9, repeat until none does. Returns the
    optimum, its score, the path (``[{"flip", "score"}, ...]``, one entry per move) and the
    margins at the optimum (score change of each single flip from it).
    """
    best, best_score, path = start, start_score, []
    while True:
        cands = [toggle(best, f) for f in flips]
        scores = scores_of(cands, f"{label}: pass {len(path) + 1}")
        i = int(np.argmin(scores))
        if scores[i] >= best_score - 1e-9:  # ties and float noise are not an improvement
            break
        best, best_score = cands[i], scores[i]
        path.append({"flip": flips[i], "score": best_score})
    return best, best_score, path, {f: s - best_score for f, s in zip(flips, scores)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/plant_identification")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--matter", type=float, default=0.02,
                    help="a single flip that moves the transient score by more than this matters")
    ap.add_argument("--max-exhaustive", type=int, default=7,
                    help="at most this many characters are enumerated exhaustively (2^n readings)")
    ap.add_argument("--sensitivity", metavar="FLIPS", default=None,
                    help="only the ρ_res sweep and the base-SMC comparison on this reading "
                         "('+'-joined flips, or 'default'); writes sensitivity.json")
    args = ap.parse_args(argv)
    if args.jobs < 1 or not 0 < args.matter < 10 or not 1 <= args.max_exhaustive <= 10:
        ap.error("--jobs >= 1, 0 < --matter < 10, 1 <= --max-exhaustive <= 10")
    if args.sensitivity is not None:
        flips = (PLANTS[DEFAULT_PLANT].flips() if args.sensitivity == "default"
                 else tuple(f for f in args.sensitivity.split("+") if f))
        try:
            reading(flips)  # refuse a bad flip before any file or process exists
        except ValueError as exc:
            ap.error(f"--sensitivity: {exc}")
        args.sensitivity = tuple(sorted(flips))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pool = Pool(args.jobs)
    try:
        return _study(args, out, pool)
    finally:
        # an executor left to the interpreter's exit hooks raised "Bad file descriptor"
        # there after every run (Python 3.11): close it while the pipes are still open
        pool.close()


def _study(args: argparse.Namespace, out: Path, pool: "Pool") -> int:
    """Stages 1-5 (or only the sensitivity runs with ``--sensitivity``); see the module doc."""
    start = time.perf_counter()
    if args.sensitivity is not None:  # the reading's sorted flips, checked by main
        return _sensitivity_only(pool, args.sensitivity, out, start)
    score = lambda tr: log_error(tr, PAPER_TR)  # noqa: E731

    # Stage 1: every single flip from the printed reading (all characters, to show which
    # ones the transient sees at all).
    base = ()
    singles = [(f,) for f in ALL_FLIPS]
    res = pool.map(transient, [base] + singles, "stage 1: single flips")
    base_score = score(res[0])
    stage1 = {f: score(r) - base_score for (f,), r in zip(singles, res[1:])}

    # Stage 2: coordinate descent on the transient over the task characters (p(0) and the
    # references); the CoMs and disturbances move it by < 0.01 (stage 1) and are left to
    # stage 4, which sees them.
    best, best_score, path, margins = coordinate_descent(
        lambda keys, desc: [score(r) for r in pool.map(transient, keys, desc)],
        base, base_score, TASK_FLIPS, "stage 2")

    matter, ranked, tied, task = _exhaustive(pool, best, margins, args, score)

    # Stage 4: coordinate descent on the steady-state score (30 s, A1–A4) over the CoM x/z
    # and disturbance characters, from the chosen task reading.
    steady_score = lambda rec: log_error(  # noqa: E731
        [rec[m]["rmse_steady"] for m in METHODS], PAPER_SS)
    cur, cur_score, path4, margins4 = coordinate_descent(
        lambda keys, desc: [steady_score(r) for r in pool.map(steady, keys, desc)],
        task, steady_score(pool.map(steady, [task], "stage 4: start")[0]), PLANT_FLIPS, "stage 4")
    adopted = adopted_reading(task, stage4_start := steady_score(pool.cache[("steady", task)]), path4)

    # Stage 5: the finalists in full (Example 1 too) and the paper's qualitative claims:
    # the chosen reading, the same plant with each tied task reading, the task reading on
    # the printed plant, and the printed reading.
    plant_part = tuple(f for f in cur if f not in TASK_FLIPS)
    finalists = list(dict.fromkeys([cur] + [tuple(sorted(k + plant_part)) for k in tied[:3]]
                                   + [task, ()]))
    stage5 = _finalists_in_full(pool, finalists)
    wall = time.perf_counter() - start

    doc = {"score": "RMS over the numbers of ln(ours / paper)", "paper_transient": PAPER_TR.tolist(),
           "as_printed_score": base_score, "stage1_single_flip_delta": stage1,
           "stage2_path": path, "best_transient": list(best), "best_transient_score": best_score,
           "margins_at_best": margins, "stage3_characters": matter, "tie": TIE,
           "tied": [list(k) for k in tied], "task": list(task),
           "ranked": [{"flips": list(k), "score": s_,
                       "transient": pool.cache[("transient", k)]} for s_, k in ranked],
           "stage4_start_score": steady_score(pool.cache[("steady", task)]),
           "stage4_path": path4, "chosen": list(cur), "chosen_steady_score": cur_score,
           "stage4_margins": margins4, "adopted": list(adopted),
           "stage4_steady": {"+".join(k) or "as_printed": v for (fn, k), v in pool.cache.items()
                             if fn == "steady"},
           "stage5": stage5, "n_transient_readings": len(ranked),
           "n_steady_readings": sum(fn == "steady" for fn, _ in pool.cache), "wall_time_s": wall}
    _write_study(out, doc, ranked, pool)
    print(f"\n{len(ranked)} + {doc['n_steady_readings']} readings scored in {wall:.0f} s; files in {out}", file=sys.stderr)
    return 0


def _sensitivity_only(pool: "Pool", flips: tuple[str, ...], out: Path, start: float) -> int:
    doc = sensitivity(pool, flips)
    doc["wall_time_s"] = time.perf_counter() - start
    (out / "sensitivity.json").write_text(json.dumps(doc, indent=1))
    print(sensitivity_markdown(doc))
    return 0


def _exhaustive(pool: "Pool", best: tuple[str, ...], margins: dict, args: argparse.Namespace,
                score: Callable) -> tuple[list, list, list, tuple[str, ...]]:
    """Stage 3: exhaustive over the task characters that matter at the optimum; the
    ranked task readings, those tied with the best, and the one chosen among them."""
    matter = sorted((f for f in TASK_FLIPS if abs(margins[f]) > args.matter), key=lambda f: margins[f])
    matter = matter[: args.max_exhaustive]
    others = tuple(f for f in best if f not in matter)
    combos = [tuple(sorted(others + c)) for n in range(len(matter) + 1)
              for c in itertools.combinations(matter, n)]
    pool.map(transient, combos, f"stage 3: 2^{len(matter)} readings")
    ranked = sorted(((score(v), k) for (fn, k), v in pool.cache.items()
                     if fn == "transient" and set(k) <= set(TASK_FLIPS)), key=lambda x: x[0])
    # Readings within TIE of the best are not told apart by the transient (the CoM and
    # disturbance characters alone move it by up to ~0.007). Among them prefer readings
    # that need no "+" to have been lost (the extraction keeps "+"), then fewer flips.
    tied = [k for s_, k in ranked if s_ <= ranked[0][0] + TIE]
    task = min(tied, key=lambda k: (sum(f.endswith(".const") for f in k), len(k), k))
    return matter, ranked, tied, task


def _finalists_in_full(pool: "Pool", finalists: list) -> list[dict]:
    """Stage 5: each finalist's full record (Example 1 too), scores and claims."""
    stage5 = []
    for k, rec in zip(finalists, pool.map(full, finalists, "stage 5: finalists")):
        ss = np.array([rec["methods"][m]["rmse_steady"] for m in METHODS])
        ch = np.array([rec["methods"][m]["chattering"] for m in METHODS])
        tr = np.array([rec["methods"][m]["rmse_transient"] for m in METHODS])
        stage5.append({"flips": list(k), "transient_score": log_error(tr, PAPER_TR),
                       "steady_score": log_error(ss, PAPER_SS), "chattering_score": log_error(ch, PAPER_CH),
                       "claims": claims(rec), "record": rec})
    return stage5


def _write_study(out: Path, doc: dict, ranked: list, pool: "Pool") -> None:
    """plant_identification.json, .csv and .png, and the report on stdout."""
    (out / "plant_identification.json").write_text(json.dumps(doc, indent=1))
    with open(out / "plant_identification.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["rank", "flips", "score"] + [f"{m}_J{j}" for m in METHODS for j in (1, 2, 3)])
        for i, (s, k) in enumerate(ranked, 1):
            w.writerow([i, "+".join(k) or "as_printed", f"{s:.5f}"]
                       + [f"{x:.5g}" for x in np.ravel(pool.cache[("transient", k)])])
    _figure(doc, out / "plant_identification.png")
    print(markdown(doc))


def _figure(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 4.4))
    s = [r["score"] for r in doc["ranked"]]
    a.plot(range(1, len(s) + 1), s, ".", ms=3)
    a.axhline(doc["as_printed_score"], color="r", lw=0.8, label="as printed")
    a.set(xlabel="rank", ylabel="transient score (RMS ln ratio, 12 numbers)", yscale="log",
          title=f"stages 1-3: {len(s)} task readings")
    a.legend()
    for ax, m, title in ((b, doc["margins_at_best"], "task flips from the transient optimum"),
                         (c, doc["stage4_margins"], "plant flips from the chosen reading")):
        names = sorted(m, key=lambda f: m[f])
        ax.barh(range(len(names)), [m[n] for n in names])
        ax.set_yticks(range(len(names)), names, fontsize=7)
        ax.set(xlabel="score change of one flip", xscale="symlog", title=title)
        ax.axvline(0, color="k", lw=0.5)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _name(flips) -> str:
    return " + ".join(flips) or "as printed"


def markdown(doc: dict) -> str:
    f = lambda x: f"{x:.3g}"  # noqa: E731
    lines = ["### Stages 1-3: top task readings by the transient score", "",
             "| rank | flips from the printed reading | score | A1 (J1, J2, J3) | A2 | A3 | A4 |",
             "|---|---|---|---|---|---|---|"]
    for i, r in enumerate(doc["ranked"][:10], 1):
        cells = [", ".join(map(f, row)) for row in r["transient"]]
        lines.append(f"| {i} | {_name(r['flips'])} | {r['score']:.4f} | " + " | ".join(cells) + " |")
    lines += ["", f"As printed: {doc['as_printed_score']:.4f}. Paper: "
              + "; ".join(", ".join(map(f, row)) for row in doc["paper_transient"]) + ". "
              f"Tied within {doc['tie']}: {'; '.join(map(_name, doc['tied']))}. Chosen task reading: "
              f"{_name(doc['task'])}.", "",
              "### Single flips of the transient score: from the printed reading (stage 1) and from the optimum", "",
              "| character | Δ from printed | Δ from the transient optimum |", "|---|---|---|"]
    for k in ALL_FLIPS:
        m = doc["margins_at_best"].get(k)
        lines.append(f"| {k} | {doc['stage1_single_flip_delta'][k]:+.4f} | "
                     f"{'' if m is None else f'{m:+.4f}'} |")
    lines += ["", f"### Stage 4: steady-state score (12 numbers, 30 s), coordinate descent from "
              f"{_name(doc['task'])} (score {doc['stage4_start_score']:.3f})", "",
              "Path: " + (", ".join(f"{p['flip']} → {p['score']:.3f}" for p in doc["stage4_path"]) or "none")
              + f". Descent optimum: {_name(doc['chosen'])} ({doc['chosen_steady_score']:.3f}). "
              f"Adopted by the resolution rule (stop at the first step gaining < {doc['tie']}): "
              f"**{_name(doc.get('adopted', doc['chosen']))}**.", "",
              "| character | Δ steady score from the chosen reading |", "|---|---|"]
    for k, v in sorted(doc["stage4_margins"].items(), key=lambda kv: kv[1]):
        lines.append(f"| {k} | {v:+.3f} |")
    claims_ = list(doc["stage5"][0]["claims"])
    lines += ["", "### Stage 5: finalists in full (30 s, Example 1 included)", "",
              "| reading | transient | steady | chattering | " + " | ".join(claims_) + " |",
              "|---" * (4 + len(claims_)) + "|"]
    for r in doc["stage5"]:
        lines.append(f"| {_name(r['flips'])} | {r['transient_score']:.3f} | "
                     f"{r['steady_score']:.3f} | {r['chattering_score']:.3f} | "
                     + " | ".join("yes" if v else "no" for v in r["claims"].values()) + " |")
    lines += ["", "| reading | method | RMSE 0–1.5 s | RMSE 1.5–30 s | Σ|Δτ| | max |D| after 1.5 s |",
              "|---|---|---|---|---|---|"]
    for r in doc["stage5"]:
        for m, v in r["record"]["methods"].items():
            lines.append(f"| {_name(r['flips'])} | {m} | {', '.join(map(f, v['rmse_transient']))} | "
                         f"{', '.join(map(f, v['rmse_steady']))} | {', '.join(map(f, v['chattering']))} | "
                         f"{', '.join(map(f, v['max_abs_D_after_1_5s']))} |")
    lines += ["", "| reading | observer settling [s] (1; 2; 3) | max |D| after 1 s | max |Ḋ| after 1 s |",
              "|---|---|---|---|"]
    for r in doc["stage5"]:
        rec = r["record"]
        st = "; ".join(", ".join(map(f, rec["observers"][o]["settling_time_s"])) for o in rec["observers"])
        lines.append(f"| {_name(r['flips'])} | {st} | {', '.join(map(f, rec['max_abs_D_after_1s']))} | "
                     f"{', '.join(map(f, rec['max_abs_Ddot_after_1s']))} |")
    return "\n".join(lines)


def sensitivity_markdown(doc: dict) -> str:
    f = lambda x: f"{x:.3g}"  # noqa: E731
    lines = [f"### ρ_res sweep (A4, 30 s, reading {_name(doc['flips'])})", "",
             "| ρ_res | decade grid | RMSE 1.5–30 s (J1, J2, J3) | worst joint / paper's A4 | "
             "Σ|Δτ| (J1, J2, J3) | Σ|Δτ| / paper (max) | "
             "θ̂ max over joints at 1, 2, 5, 10, 20, 30 s |", "|---|---|---|---|---|---|---|"]
    for r in doc["rho_res"]:
        ratio = float(np.max(np.asarray(r["chattering"]) / PAPER_CH[3]))
        err = float(np.max(np.asarray(r["rmse_steady"]) / PAPER_SS[3]))
        lines.append(f"| {r['rho_res']:g} | {'yes' if r['rho_res'] in RHO_RES_DECADES else ''} | "
                     f"{', '.join(map(f, r['rmse_steady']))} | {err:.2f} | "
                     f"{', '.join(map(f, r['chattering']))} | {ratio:.2f} | "
                     f"{', '.join(map(f, r['theta_max_at'].values()))} |")
    decades = [r for r in doc["rho_res"] if r["rho_res"] in RHO_RES_DECADES]
    lines += ["", f"Chosen by the rule: ρ_res = {doc['rho_res_chosen']:g} on the {len(doc['rho_res'])} "
              f"values; on the {len(decades)} decades alone (the first sweep) the same rule picks "
              f"ρ_res = {choose_rho_res(decades):g}.", "",
              "### Example 1's base SMC", "",
              "| base law | observer | RMS 0–1 s | RMS 1 s–end | settling [s] |", "|---|---|---|---|---|"]
    for r in doc["reaching"]:
        for o, m in r["observers"].items():
            lines.append(f"| {r['reaching']} | {o} | {', '.join(map(f, m['rms_first_s']))} | "
                         f"{', '.join(map(f, m['rms_rest']))} | "
                         + ", ".join(f(t) + ("" if ok else "*") for t, ok in zip(m["settling_time_s"], m["settled"]))
                         + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
