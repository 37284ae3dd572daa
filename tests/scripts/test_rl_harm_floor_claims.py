"""The harm-floor numbers quoted in docs/rl_results.md and the README, recomputed from the
stored summaries of ``scripts/rl_harm_floor.py`` (docs/rl_harm_floor.json)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
STORED = json.loads((ROOT / "docs" / "rl_harm_floor.json").read_text())
DOC = (ROOT / "docs" / "rl_results.md").read_text()
README = (ROOT / "README.md").read_text()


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
    assert "on 2 of 9" in README and "on 7 of 40 training episodes" in README
    assert "8 of the 40 training" in DOC and "moves 28 of them" in DOC
