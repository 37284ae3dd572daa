"""The `fresh` suite's numbers quoted in docs/rl_results.md, recomputed from the stored
harm metrics of every run (docs/data/rl_fresh_suite.json) with the study's own harm rule."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agents.suite_eval import BASELINE, harm
from agents.suites import suite

ROOT = Path(__file__).resolve().parents[2]
STORED = json.loads((ROOT / "docs" / "data" / "rl_fresh_suite.json").read_text())
DOC = (ROOT / "docs" / "rl_results.md").read_text()
AGENTS = (ROOT / "docs" / "agents.md").read_text()  # the RL headline
RESULTS = STORED["residual"]["results"]
PURE = STORED["pure"]["results"]
FAMILIES = {"default": "residual_", "restoring only": "residual_restoring_"}


def _label(prefix: str, seed: int) -> str:
    (label,) = [k for k in RESULTS if k.startswith(f"{prefix}{seed}/")]
    return label


def _hard_changes(per: dict) -> dict[str, float]:
    """Per hard episode: the change of the steady-state RMSE on the joint A4 holds worst."""
    base = RESULTS[BASELINE]
    out = {}
    for ep in suite("fresh"):
        if ep.hard:
            j = int(np.argmax(base[ep.name]["rmse_steady"]))
            out[ep.name] = per[ep.name]["rmse_steady"][j] / base[ep.name]["rmse_steady"][j] - 1.0
    return out


def _pct(x: float) -> str:
    return f"{x:+.0%}".replace("-", "−") if round(abs(x) * 100) else "0%"


def test_the_stored_runs_are_the_fresh_suite():
    assert [e["name"] for e in STORED["episodes"]] == [e.name for e in suite("fresh")]
    assert [e["seed"] for e in STORED["episodes"]] == [e.seed for e in suite("fresh")]
    assert STORED["duration_s"] == 13.0
    assert len(RESULTS) == 11  # A4 and 5 seeds of each design
    assert len(PURE) == 12  # 5 + 5 seeds of pure PPO, 2 of pure SAC (A4 as in RESULTS)


@pytest.mark.parametrize("design", list(FAMILIES))
@pytest.mark.parametrize("seed", range(5))
def test_each_table_row_is_the_stored_run(design, seed):
    per = RESULTS[_label(FAMILIES[design], seed)]
    h = harm(per, RESULTS[BASELINE])
    changes = _hard_changes(per)
    median = float(np.median(list(changes.values())))
    prefix = f"| {design} | {seed} | {h['fraction']:.0%} | "
    (row,) = [line for line in DOC.splitlines() if line.startswith(prefix)]
    cells = [c.strip() for c in row.strip("|").split("|")]
    worst = h["worst_per_episode"]
    harmed = ", ".join(f"{n} {worst[n]:+.0%}" for n in h["harmed"]) or "—"
    assert cells[3] == harmed
    assert cells[4] == f"{median:+.1%}".replace("-", "−")
    assert cells[5:] == [_pct(changes[ep.name]) for ep in suite("fresh") if ep.hard]


def test_the_aggregates_in_the_prose():
    for design, text in (("default", "harm 23% [17%, 33%]"), ("restoring only", "harm 8% [0%, 17%]")):
        fractions = [harm(RESULTS[_label(FAMILIES[design], s)], RESULTS[BASELINE])["fraction"] for s in range(5)]
        assert f"harm {np.mean(fractions):.0%} [{min(fractions):.0%}, {max(fractions):.0%}]" == text
        assert text in DOC
        low, high = text[text.index("[") + 1:-1].split(", ")
        assert f"{text.split()[1]} [{low[:-1]}–{high}]" in AGENTS  # "23% [17–33%]"
    means = []
    for design, text in (("default", "+5.6% [−24.5%, +78.4%]"), ("restoring only", "−5.0% [−22.2%, 0%]")):
        medians = [float(np.median(list(_hard_changes(RESULTS[_label(FAMILIES[design], s)]).values())))
                   for s in range(5)]
        lo = f"{min(medians):+.1%}".replace("-", "−")
        hi = "0%" if max(medians) == 0.0 else f"{max(medians):+.1%}".replace("-", "−")
        assert f"{np.mean(medians):+.1%}".replace("-", "−") + f" [{lo}, {hi}]" == text
        assert text in DOC
        means.append(f"{np.mean(medians):+.1%}".replace("-", "−"))
    assert f"hard half {means[0]} and {means[1]} (mean by seed)" in AGENTS
    # "one easy episode ... moves joint 1's steady-state RMSE by −3.7% … +4.1%"
    base = RESULTS[BASELINE]["offset_random_b"]["rmse_steady"][0]
    moves = [RESULTS[k]["offset_random_b"]["rmse_steady"][0] / base - 1 for k in RESULTS if k != BASELINE]
    assert (f"{min(moves):+.1%}", f"{max(moves):+.1%}") == ("-3.7%", "+4.1%")
    assert "−3.7% … +4.1%" in DOC


PURE_ROWS = {  # the doc's row label -> the runs' label prefixes
    "pure_ppo_normrew (the default)": ["pure_ppo_normrew_long_0/"] + [f"pure_ppo_normrew_{i}/" for i in range(1, 5)],
    "pure_ppo_normrew_halfscale": [f"pure_ppo_normrew_halfscale_{i}/" for i in range(5)],
    "pure_sac_normrew (below)": ["pure_sac_normrew_0/", "pure_sac_normrew_1/"],
}


@pytest.mark.parametrize("row", list(PURE_ROWS))
def test_the_pure_rows_are_the_stored_runs(row):
    labels = [next(k for k in PURE if k.startswith(p)) for p in PURE_ROWS[row]]
    lost, medians = [], []
    for label in labels:
        per = PURE[label]
        lost.append(sum(r["terminated"] for r in per.values()))
        kept = np.array([r["rmse_steady"] for r in per.values() if not r["terminated"]], float)
        medians.append(np.median(kept, axis=0))
    medians = np.array(medians)
    rmse = ", ".join(f"{x:.2g}" for x in np.median(medians, axis=0))
    cell = f"{rmse} ({medians.min():.2g}–{medians.max():.2g})"
    lines = DOC.splitlines()
    head = next(i for i, l in enumerate(lines) if "| left the workspace (of 12), per seed |" in l)
    table = [l.strip() for l in lines[head + 2:head + 2 + len(PURE_ROWS)]]
    (line,) = [l for l in table if l.startswith(f"| {row} |")]
    cells = [c.strip() for c in line.strip().strip("|").split("|")]
    (budget,) = {label.rsplit("/budget_", 1)[1] for label in labels}  # the runs' own budget
    assert cells[1] == budget
    assert cells[2] == str(len(labels))
    assert cells[3] == ", ".join(map(str, lost))
    assert cells[4] == cell


def test_the_remaining_numbers_of_the_prose():
    # The section's other numbers, each from the stored runs (a doc edited by hand could
    # change any of them and the tests above would still pass).
    section = DOC[DOC.index("## A second held-out draw"):DOC.index("## The bars, measured")]
    prose = " ".join(section.split())  # the doc wraps lines anywhere
    base = RESULTS[BASELINE]
    e1 = f"{base['offset_random_b']['max_abs_error_steady'][0]:.1e}".replace("e-0", "e-")
    assert f"max |e1| {e1} rad after 1.5 s" in prose  # "7.4e-5"
    medians = {(d, s): float(np.median(list(_hard_changes(RESULTS[_label(FAMILIES[d], s)]).values())))
               for d in FAMILIES for s in range(5)}
    pct1 = lambda x: f"{x:+.1%}".replace("-", "−")  # noqa: E731
    assert (f"(seed 1: {pct1(medians['default', 1])}) or nearly (seed 2: {pct1(medians['default', 2])})"
            in prose)
    per = RESULTS[_label("residual_", 3)]["disturbance225_random"]["rmse_steady"][2]
    assert f"makes joint 3 ×{per / base['disturbance225_random']['rmse_steady'][2]:.0f} worse" in prose
    # restoring_only's harm: which joints, and its range over every harmed episode.
    from agents.suite_eval import HARM_METRICS, HARM_TOLERANCE, relative

    excess, joints = [], set()
    for s in range(5):
        per = RESULTS[_label(FAMILIES["restoring only"], s)]
        rel = np.stack([relative(per, base, m) for m in HARM_METRICS])  # (metric, episode, joint)
        joints |= {int(j) + 1 for j in np.argwhere(rel > HARM_TOLERANCE)[:, 2]}
        excess += [w for w in harm(per, base)["worst_per_episode"].values() if w > HARM_TOLERANCE]
    assert joints == {1, 2}
    assert f"(joints 1–2 of the heavy episodes, {min(excess):+.0%} … {max(excess):+.0%})" in prose
    best = min(range(5), key=lambda s: medians["restoring only", s])
    assert medians["restoring only", best] < -0.2 and sum(medians["restoring only", s] < -0.2 for s in range(5)) == 1
    assert f"Seed {best} is the only one that clears −20% ({pct1(medians['restoring only', best])})" in prose
    # The `test` numbers it compares with are the doc's own, quoted from their sections.
    for quoted in ("25% [17%, 33%]", "+15% [−17%, +87%]", "7% [0%, 8%]", "−4% [−10%, 0%]"):
        assert f"(on `test`: {quoted})" in prose
        assert DOC.replace(section, "").count(quoted) >= 1, quoted
