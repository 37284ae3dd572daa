"""The identification script's scoring and selection rules, and the registry agreeing with
the stored study (docs/data/plant_identification/plant_identification.json)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from fara_gym.plants import DEFAULT_PLANT, PLANTS

ROOT = Path(__file__).resolve().parents[2]
STUDY = ROOT / "docs" / "data" / "plant_identification" / "plant_identification.json"


@pytest.fixture(scope="module")
def pi():
    spec = importlib.util.spec_from_file_location("plant_identification",
                                                  ROOT / "scripts" / "plant_identification.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_log_error_is_the_rms_of_log_ratios(pi):
    paper = np.array([1.0, 2.0, 4.0])
    assert pi.log_error(paper, paper) == 0.0
    # a factor 2 on every number is ln 2, whichever side
    assert pi.log_error(2 * paper, paper) == pytest.approx(math.log(2), rel=1e-15)
    assert pi.log_error(paper / 2, paper) == pytest.approx(math.log(2), rel=1e-15)
    assert pi.log_error([1.0, 2.0, 16.0], paper) == pytest.approx(math.log(4) / math.sqrt(3), rel=1e-15)
    for bad in ([1.0, np.nan, 4.0], [1.0, 0.0, 4.0], [1.0, -2.0, 4.0]):
        assert pi.log_error(bad, paper) == math.inf  # a diverged run never wins


def test_adopted_reading_stops_at_the_first_tie(pi):
    path = [{"flip": "com3.z", "score": 1.5}, {"flip": "dist3.2", "score": 1.495},
            {"flip": "com2.x", "score": 1.48}]
    assert pi.adopted_reading(("p0.2",), 2.9, path) == ("com3.z", "p0.2")
    assert pi.adopted_reading(("p0.2",), 2.9, path[:1]) == ("com3.z", "p0.2")
    assert pi.adopted_reading(("p0.2",), 1.505, path) == ("p0.2",)  # first step a tie too
    assert pi.adopted_reading((), 2.0, []) == ()


def test_choose_rho_res_takes_the_lowest_error_within_the_chattering_bound(pi):
    paper = pi.PAPER_CH[3]
    rows = [{"rho_res": 1e-3, "rmse_steady": [4e-7, 6e-7, 3e-6], "chattering": list(paper), "terminated": False},
            {"rho_res": 1e-7, "rmse_steady": [2e-7, 2e-7, 5e-7], "chattering": list(1.9 * paper), "terminated": False},
            {"rho_res": 1e-9, "rmse_steady": [1e-7, 1e-7, 1e-7], "chattering": list(2.1 * paper), "terminated": False}]
    assert pi.choose_rho_res(rows) == 1e-7  # 1e-9 is better but chatters > 2x the paper


def test_registry_default_is_the_studys_adopted_reading():
    study = json.loads(STUDY.read_text())
    assert sorted(PLANTS[DEFAULT_PLANT].flips()) == sorted(study["adopted"])
    assert sorted(PLANTS["descent_optimum"].flips()) == sorted(study["chosen"])
    assert PLANTS["as_printed"].flips() == ()
    # the ranking's best transient reading beats the printed one by the margin the report cites
    assert study["ranked"][0]["score"] < study["as_printed_score"] / 2


REPORT = ROOT / "docs" / "plant_identification.md"
SENS = ROOT / "docs" / "data" / "plant_identification" / "sensitivity.json"
FULL = ROOT / "docs" / "data" / "plant_identification" / "identified_full.json"


def test_report_tables_are_the_stored_studys(pi):
    # The report pastes what the script prints; regenerated from the stored JSON they
    # must be in the report verbatim.
    text = REPORT.read_text()
    for block in (pi.markdown(json.loads(STUDY.read_text())),
                  pi.sensitivity_markdown(json.loads(SENS.read_text()))):
        missing = [line for line in block.splitlines() if line.strip() and line not in text]
        assert not missing, missing[:3]


def _e(xs) -> str:
    """Numbers as the report writes them: 3 significant digits, exponent without a 0."""
    return ", ".join(f"{x:.3g}" for x in xs).replace("e-0", "e-")


def test_report_text_quotes_the_stored_numbers(pi):
    study, sens, full = (json.loads(p.read_text()) for p in (STUDY, SENS, FULL))
    text = REPORT.read_text()
    path = study["stage4_path"]
    rows = {r["rho_res"]: r for r in sens["rho_res"]}
    chat = {k: np.max(np.asarray(r["chattering"]) / pi.PAPER_CH[3]) for k, r in rows.items()}
    err = {k: np.max(np.asarray(r["rmse_steady"]) / pi.PAPER_SS[3]) for k, r in rows.items()}
    tied = sorted(r["score"] for r in study["ranked"] if r["score"] <= study["ranked"][0]["score"] + pi.TIE)
    quoted = [
        f"{study['as_printed_score']:.3f}",
        f"{path[0]['score']:.3f}",  # com3.z's step
        f"for {path[0]['score'] - path[1]['score']:.3f}", f"for {path[1]['score'] - path[2]['score']:.3f} more",
        f"{tied[0]:.4f} vs {[s for s in tied if s > tied[0] + 1e-3][0]:.4f}",
        f"{study['stage4_margins']['com3.x']:+.3f} if flipped",
        f"**ρ_res = {sens['rho_res_chosen']:g}**".replace("e-0", "e-"),
        f"{sens['wall_time_s']:.0f} s with 2 workers", f"{len(rows)} values of ρ_res",
        f"1e-6 passed the chattering bound at {chat[1e-6]:.2f}× the paper's",
        f"1e-7 failed\nit at {chat[1e-7]:.2f}×",
        f"is {_e(rows[2e-7]['rmse_steady'])} rad and its chattering ≤ {chat[2e-7]:.2f}× the paper's (joint 2)",
        f"joint 3's {_e(rows[2e-7]['rmse_steady'][2:])} rad is {100 * (1 - rows[2e-7]['rmse_steady'][2] / 1e-6):.1f}% below",
        f"5e-7, joint 3 is {_e(rows[5e-7]['rmse_steady'][2:])} and misses it",
        f"chattering, {chat[2e-7]:.2f}× the paper's, is {100 * (1 - chat[2e-7] / 2):.1f}% below the rule's 2×",
        f"1e-7, it is {chat[1e-7]:.2f}× and the rule refuses it",
        f"({err[2e-8]:.2f} times the paper's A4 at 2e-8, {err[5e-8]:.2f} at 5e-8)",
        f"to ~{rows[1e-3]['theta_max_at']['30']:.0e} by 30 s",
        f"({', '.join(f'{x:.1e}' for x in rows[1e-5]['rmse_steady'])} rad)".replace("e-0", "e-"),
        f"{rows[5e-6]['theta_max_at']['30']:.1e} at 5e-6, {rows[1e-6]['theta_max_at']['30']:.1e} at 1e-6,\n  "
        f"{rows[2e-7]['theta_max_at']['30']:.1e} at 2e-7".replace("e-0", "e-"),
        f"{chat[1e-8]:.2f}× at 1e-8,\n  {chat[1e-9]:.2f}× at 1e-9",
        f"{max(full['max_abs_Ddot_after_1s']):.1f} rad/s³",
    ]
    missing = [q for q in quoted if q not in text]
    assert not missing, missing
    assert sens["rho_res_chosen"] == 2e-7  # the config default the README and the docstring cite
    assert pi.choose_rho_res([r for r in sens["rho_res"] if r["rho_res"] in pi.RHO_RES_DECADES]) == 1e-6
    assert [r["rho_res"] for r in sens["rho_res"]] == list(pi.RHO_RES)  # the stored sweep is this grid
    # the rule's pick is where the report says: every finer value that beats it on error
    # breaks the chattering bound, and its neighbour above misses the 1e-6 bar on joint 3
    assert all(chat[k] > 2 for k in rows if err[k] < err[2e-7])
    assert rows[5e-7]["rmse_steady"][2] > 1e-6 >= max(rows[2e-7]["rmse_steady"])
    from controllers import AFxTSMCConfig

    assert AFxTSMCConfig().rho_res == sens["rho_res_chosen"]
    assert full["claims"]["observer3_settles"] and full["claims"]["Ddot_within_pi3"]
    assert full["claims"]["D_within_kappa_A1_A2"]


# --- the coordinate descent of stages 2 and 4, written once --------------------------------
# The 35-minute study was not rerun after the two loops were merged into
# ``coordinate_descent``. Two checks stand in for it: (1) on synthetic scores the merged
# function asks for the same readings in the same order and returns the same optimum, path
# and margins as frozen copies of the two old loops; (2) replayed on the stored study's own
# scores it reproduces the stored stage-2 and stage-4 paths, optima and margins exactly.


class _SerialPool:
    """Pool.map without processes; records every request (label, readings)."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, list]] = []

    def map(self, fn, keys, desc):
        self.calls.append((desc, [tuple(k) for k in keys]))
        return [fn(tuple(sorted(k))) for k in keys]


def _old_stage2(pool, transient, score, base, base_score, task_flips, toggle):
    # frozen verbatim from scripts/plant_identification.py before the merge (commit ae1be61)
    best, best_score, path = base, base_score, []
    while True:
        cands = [toggle(best, f) for f in task_flips]
        res = pool.map(transient, cands, f"stage 2: pass {len(path) + 1}")
        scores = [score(r) for r in res]
        i = int(np.argmin(scores))
        if scores[i] >= best_score - 1e-9:
            break
        best, best_score = cands[i], scores[i]
        path.append({"flip": task_flips[i], "score": best_score})
    margins = {f: s - best_score for f, s in zip(task_flips, scores)}
    return best, best_score, path, margins


def _old_stage4(pool, steady, steady_score, task, plant_flips, toggle):
    # frozen verbatim from scripts/plant_identification.py before the merge (commit ae1be61)
    cur = task
    cur_score = steady_score(pool.map(steady, [cur], "stage 4: start")[0])
    path4 = []
    while True:
        cands = [toggle(cur, f) for f in plant_flips]
        res = pool.map(steady, cands, f"stage 4: pass {len(path4) + 1}")
        scores = [steady_score(r) for r in res]
        i = int(np.argmin(scores))
        if scores[i] >= cur_score - 1e-9:
            break
        cur, cur_score = cands[i], scores[i]
        path4.append({"flip": plant_flips[i], "score": cur_score})
    margins4 = {f: s - cur_score for f, s in zip(plant_flips, scores)}
    return cur, cur_score, path4, margins4


def _synthetic(pi, seed: int, quantum: float):
    """A deterministic rugged landscape over the 24 flips (an Ising energy with random
    fields and couplings), seen through Table 2's shape: transient(flips) -> (4, 3) and
    steady(flips) -> {method: {"rmse_steady": (3,)}}. ``quantum`` > 0 rounds the energy
    so that exact ties occur (argmin must then break them the same way)."""
    rng = np.random.default_rng(seed)
    n = len(pi.ALL_FLIPS)
    h, J = rng.normal(0, 1, n), np.triu(rng.normal(0, 0.6, (n, n)), 1)
    w_tr, w_ss = rng.uniform(0.2, 1.0, (4, 3)), rng.uniform(0.2, 1.0, (4, 3))
    index = {f: i for i, f in enumerate(pi.ALL_FLIPS)}

    def energy(flips):
        x = np.zeros(n)
        x[[index[f] for f in flips]] = 1.0
        e = float(h @ x + x @ J @ x)
        # the score is exp(e)·rms(w): monotone in e, so each descent lowers the energy
        return math.exp(round(e / quantum) * quantum if quantum else e)

    def transient(flips):
        return (pi.PAPER_TR * np.exp(w_tr * energy(flips))).tolist()

    def steady(flips):
        return {m: {"rmse_steady": (pi.PAPER_SS[k] * np.exp(w_ss[k] * energy(flips))).tolist()}
                for k, m in enumerate(pi.METHODS)}

    return transient, steady


@pytest.mark.parametrize("seed", range(12))
def test_coordinate_descent_is_both_old_stage_loops(pi, seed):
    quantum = 0.25 if seed % 3 == 0 else 0.0
    transient, steady = _synthetic(pi, seed, quantum)
    score = lambda tr: pi.log_error(tr, pi.PAPER_TR)  # noqa: E731  (as main's stage 2)
    steady_score = lambda rec: pi.log_error([rec[m]["rmse_steady"] for m in pi.METHODS], pi.PAPER_SS)  # noqa: E731
    rng = np.random.default_rng(100 + seed)
    starts = [()] + [tuple(sorted(rng.choice(pi.TASK_FLIPS, k, replace=False))) for k in (1, 3)]
    moves = 0
    for base in starts:
        old_pool, new_pool = _SerialPool(), _SerialPool()
        base_score = score(transient(base))
        old = _old_stage2(old_pool, transient, score, base, base_score, pi.TASK_FLIPS, pi.toggle)
        new = pi.coordinate_descent(lambda keys, desc: [score(r) for r in new_pool.map(transient, keys, desc)],
                                    base, base_score, pi.TASK_FLIPS, "stage 2")
        assert new == old and new_pool.calls == old_pool.calls
        moves += len(old[2])
        # stage 4 from the stage-2 optimum (as main does), over the plant characters
        task = old[0]
        old_pool, new_pool = _SerialPool(), _SerialPool()
        old4 = _old_stage4(old_pool, steady, steady_score, task, pi.PLANT_FLIPS, pi.toggle)
        new4 = pi.coordinate_descent(
            lambda keys, desc: [steady_score(r) for r in new_pool.map(steady, keys, desc)],
            task, steady_score(new_pool.map(steady, [task], "stage 4: start")[0]), pi.PLANT_FLIPS, "stage 4")
        assert new4 == old4 and new_pool.calls == old_pool.calls
        moves += len(old4[2])
    assert moves >= 6  # the landscapes make the descents move: the comparison is not vacuous


def test_coordinate_descent_replays_the_stored_study(pi):
    # Stage 2 and 4 on the scores the study stored (every reading either descent visited is
    # in the stored cache): the merged function must retrace the stored paths exactly.
    study = json.loads(STUDY.read_text())
    tr_score = {tuple(sorted(r["flips"])): r["score"] for r in study["ranked"]}
    best, best_score, path, margins = pi.coordinate_descent(
        lambda keys, desc: [tr_score[tuple(sorted(k))] for k in keys],
        (), study["as_printed_score"], pi.TASK_FLIPS, "stage 2")
    assert list(best) == study["best_transient"] and best_score == study["best_transient_score"]
    assert path == study["stage2_path"] and margins == study["margins_at_best"]

    def ss(keys, desc):
        return [pi.log_error([study["stage4_steady"]["+".join(sorted(k)) or "as_printed"][m]["rmse_steady"]
                              for m in pi.METHODS], pi.PAPER_SS) for k in keys]

    task = tuple(study["task"])
    cur, cur_score, path4, margins4 = pi.coordinate_descent(
        ss, task, study["stage4_start_score"], pi.PLANT_FLIPS, "stage 4")
    assert list(cur) == study["chosen"] and cur_score == study["chosen_steady_score"]
    assert path4 == study["stage4_path"] and margins4 == study["stage4_margins"]
    assert len(path) == 2 and len(path4) == 3  # both stored descents moved more than once


@pytest.mark.parametrize("bad", ["com9.x", "com3.z+p0.7", "ref2.sin"])
def test_a_bad_sensitivity_reading_exits_2_before_any_file(pi, tmp_path, capsys, bad):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        pi.main(["--out", str(out), "--sensitivity", bad])
    assert exc.value.code == 2 and not out.exists()
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--sensitivity" in err and bad.split("+")[-1] in err, err
