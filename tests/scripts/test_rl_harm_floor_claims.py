"""The harm-floor numbers quoted in docs/rl_results.md and docs/agents.md, recomputed from the
stored summaries of ``scripts/rl_harm_floor.py`` (docs/data/rl_harm_floor.json)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
STORED = json.loads((ROOT / "docs" / "data" / "rl_harm_floor.json").read_text())
DOC = (ROOT / "docs" / "rl_results.md").read_text()
AGENTS = (ROOT / "docs" / "agents.md").read_text()  # the RL headline


def _row(suite: str, gated: bool, torque: str) -> dict:
    return STORED[suite]["summary"][f"{'gated' if gated else 'ungated'} {torque} N·m on J3"]


def _cells(suite: str, gated: bool, torque: str) -> tuple[int, int, int, str, str]:
    row = _row(suite, gated, torque)
    h = row["harm"]
    return (len(row["changed"]), len(h["harmed"]), len(row["better"]), f"{h['fraction']:.0%}",
            f"{h['worst']:+.1%}")


@pytest.mark.parametrize("suite, n", [("design", 40), ("test", 12)])
def test_the_doc_tables_are_the_stored_summaries(suite, n):
    assert STORED[suite]["episodes"] == n
    # The doc's table rows: input | changed | harm | better | fraction | worst (where).
    for gated in (True, False):
        for torque, label in (("1e-06", "1e-6"), ("0.001", "1e-3")):
            changed, harmed, better, fraction, worst = _cells(suite, gated, torque)
            prefix = f"| {'gated' if gated else 'ungated'} {label} N·m on J3 | {changed} | {harmed} | {better} | {fraction}"
            rows = [line for line in DOC.splitlines() if line.startswith(prefix)]
            assert rows, f"no row {prefix!r} in docs/rl_results.md"
            if harmed or worst != "+0.0%":
                assert any(worst in r for r in rows), (prefix, worst)


def test_the_prose_counts_are_the_stored_ones():
    gated = _row("design", True, "0.001")
    assert (len(gated["harm"]["harmed"]), len(gated["changed"])) == (2, 9)
    ungated = _row("design", False, "1e-06")
    assert len(ungated["harm"]["harmed"]) == 7 and STORED["design"]["episodes"] == 40
    both = set(ungated["harm"]["harmed"]) | set(ungated["better"])
    assert len(both) == 8  # "8 of the 40 ... 7 worse, 2 better, one episode both ways"
    big = _row("design", False, "0.001")
    assert len(set(big["harm"]["harmed"]) | set(big["better"])) == 28
    assert "on 2 of 9" in AGENTS and "on 7 of 40 training episodes" in AGENTS
    assert "8 of the 40 training" in DOC and "moves 28 of them" in DOC


SAMPLE = STORED["sample"]
SAMPLE_ROWS = {"1e-4": "gated 0.0001 N·m on J3", "1e-3": "gated 0.001 N·m on J3", "1e-2": "gated 0.01 N·m on J3"}


def test_the_sample_table_is_the_stored_summary():
    assert (SAMPLE["drawn"], SAMPLE["gate_open"]) == (300, 100)
    assert "--sample 300 --sample-seed 23 --gate-open-only" in SAMPLE["command"]
    for label, key in SAMPLE_ROWS.items():
        row = SAMPLE["summary"][key]
        lo, hi = row["interval"]
        prefix = (f"| gated {label} N·m on J3 | {row['changed']} | {len(row['harmed'])} | {len(row['better'])} | "
                  f"{row['fraction']:.0%} [{lo:.0%}, {hi:.0%}] | {row['worst']:+.1%} (`{row['worst_at'].split()[0]}` J2 max")
        assert prefix in DOC, prefix
        assert row["fraction"] == len(row["harmed"]) / SAMPLE["gate_open"]


def test_the_sample_prose_is_the_stored_cells():
    rows = [SAMPLE["summary"][k] for k in SAMPLE_ROWS.values()]
    # Joint 3, where the input acts: the largest |change| of its steady-state RMSE per input.
    j3 = [max(abs(x) for x in r["j3_rmse_steady_rel"]) for r in rows]
    assert [f"{x:.2%}" if x < 0.01 else f"{x:.1%}" for x in j3] == ["0.25%", "0.35%", "3.2%"]
    assert "by more than 0.25%,\n  0.35% and 3.2%" in DOC
    # Every harmed cell is on joint 1 or 2, where A4 is at most 4.9e-6 rad.
    cells = [c for r in rows for c in r["harmed_cells"]]
    assert {c["joint"] for c in cells} == {1, 2}
    assert f"{max(c['a4'] for c in cells):.1e}" == "4.9e-06" and "at most 4.9e-6 rad" in DOC
    assert [(len(r["harmed"]), len(r["better"])) for r in rows] == [(14, 14), (15, 19), (20, 24)]
    assert "(14 and 14, 15 and 19, 20 and 24)" in DOC


def test_the_chance_of_passing_the_harm_bar_is_the_arithmetic_of_the_stored_rate():
    row = SAMPLE["summary"][SAMPLE_ROWS["1e-4"]]
    p, (lo, hi) = row["fraction"], row["interval"]
    # 4 gate-open test episodes (those a gated input changes at all) × 5 seeds.
    runs = 5 * len(_row("test", True, "0.001")["changed"])
    assert runs == 20
    assert f"{(1 - p) ** runs:.1%}" == "4.9%" and f"{(1 - lo) ** runs:.0%}" == "17%"
    assert f"{(1 - hi) ** runs:.1%}" == "0.7%"
    p20 = SAMPLE["summary"][SAMPLE_ROWS["1e-2"]]["fraction"]
    assert f"{(1 - p20) ** runs:.1%}" == "1.2%"
    assert f"{(1 - p) ** 25:.1%}" == "2.3%"
    assert "4.9% at p = 14% (17% … 0.7% over the interval), 1.2% at p = 20%" in DOC
    assert "(1 − p)²⁵ = 2.3% at 14%" in DOC


def test_fresh_opens_the_gate_on_five_episodes():
    yaml = pytest.importorskip("yaml")
    block = yaml.safe_load((ROOT / "agents" / "hyperparams" / "sac.yml").read_text())["FaraAT2Residual-v0"]
    floor = block["env_kwargs"]["gate_floor"]
    a4 = json.loads((ROOT / "docs" / "data" / "rl_fresh_suite.json").read_text())["residual"]["results"]["A4"]
    opened = [n for n, m in a4.items() if any(v > f for v, f in zip(m["max_abs_error_steady"], floor))]
    assert len(opened) == 5 and "(5 on `fresh`): 20 runs (25)" in DOC


def test_the_readme_quotes_the_sample():
    rates = [SAMPLE["summary"][k]["fraction"] for k in SAMPLE_ROWS.values()]
    assert f"{100 * min(rates):.0f}–{max(rates):.0%}" == "14–20%"
    assert "count\nas harm on 14–20%" in AGENTS and "100 training episodes" in AGENTS
    assert "with a probability of ~5%" in AGENTS  # (1 − 0.14)²⁰ = 4.9%, tested above


def test_the_second_draw_is_the_stored_one():
    b = STORED["sample_b"]
    (row,) = b["summary"].values()
    lo, hi = row["interval"]
    assert (b["drawn"], b["gate_open"], len(row["harmed"])) == (300, 117, 20)
    assert "--sample-seed 29" in b["command"]
    assert f"{row['fraction']:.0%} [{lo:.0%}, {hi:.0%}]" == "17% [11%, 25%]"
    assert {c["joint"] for c in row["harmed_cells"]} == {1, 2}
    assert f"{max(c['a4'] for c in row['harmed_cells']):.1e}" == "1.8e-05"
    assert f"{max(abs(x) for x in row['j3_rmse_steady_rel']):.2%}" == "0.15%"
    assert ("A4 leaves the floors on 117 of 300, and 1e-4 N·m on joint 3 counts as harm on 20\n"
            "  of them, 17% [11%, 25%], again all on joints 1–2 (A4 there at most 1.8e-5 rad)") in DOC


@pytest.mark.parametrize("key, opened, harming, changed", [
    ("test_inputs", 4, ["0.0003", "0.003", "0.03"], 4),
    ("fresh_inputs", 5, ["0.0001", "0.003", "0.01", "0.03"], 4),
])
def test_the_inputs_on_the_bars_own_episodes_are_the_stored_ones(key, opened, harming, changed):
    stored = STORED[key]
    assert len(stored["gate_open"]) == opened and len(stored["torques"]) == 8
    harmed = {label.split()[1]: len(row["harmed"]) for label, row in stored["summary"].items()}
    assert sorted(k for k, v in harmed.items() if v) == sorted(harming)
    assert set(harmed.values()) <= {0, 1}  # one episode each
    assert {len(row["changed"]) for row in stored["summary"].values()} == {changed}
    rate = sum(harmed.values()) / (8 * changed)
    clean = (1 - sum(1 for v in harmed.values() if v) / 8) ** 5
    if key == "test_inputs":
        assert f"{rate:.0%}" == "9%" and f"{clean:.0%}" == "10%"
        assert "(3e-4, 3e-3 and 3e-2 N·m; 1e-3 and 1e-2 do not)" in DOC
        assert "(5/8)⁵ ≈ 10%" in DOC
    else:
        assert rate == 4 / 32
        assert f"{clean:.0%}" == "3%" and "(4/8)⁵ ≈ 3%" in DOC
        assert "(1e-4, 3e-3,\n1e-2 and 3e-2 N·m)" in DOC
    assert "3 and 4 of the 32 changed-episode runs (9% and 12.5%)" in DOC
