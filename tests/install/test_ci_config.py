"""The default run and CI split the suite by cost without gaps or repeats: pyproject's
addopts deselect the markers ``slow`` and ``integration`` (both declared, strictly), and
``.ci/run`` runs, after the README's quick start (the default run), exactly those."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
COSTLY = ("slow", "integration")


def _pytest_options() -> dict:
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]


def test_the_costly_markers_are_declared_and_deselected_by_default():
    options = _pytest_options()
    declared = {m.split(":")[0].strip() for m in options["markers"]}
    assert set(COSTLY) <= declared
    args = shlex.split(options["addopts"])
    assert "--strict-markers" in args  # a misspelt marker is an error, not a test run by default
    assert args[args.index("-m") + 1] == "not slow and not integration"


def test_ci_runs_the_deselected_tests_after_the_quick_start():
    ci = (ROOT / ".ci" / "run").read_text()
    quick = ci.index('bash -euo pipefail "$work/quickstart.sh"')
    runs = [m for m in re.finditer(r'^python -m pytest .*-m "([^"]*)"', ci, re.M)]
    assert len(runs) == 1, "CI must run the deselected tests once"
    assert runs[0].group(1) == "slow or integration" and runs[0].start() > quick


def test_default_and_costly_expressions_partition_the_suite():
    # Each test runs in exactly one of the two: the expressions are complements for every
    # combination of the two marks (pytest's -m grammar is Python's and/or/not on names).
    default = shlex.split(_pytest_options()["addopts"])
    default = default[default.index("-m") + 1]
    costly = re.search(r'^python -m pytest .*-m "([^"]*)"', (ROOT / ".ci" / "run").read_text(), re.M).group(1)
    for slow in (False, True):
        for integration in (False, True):
            marks = {"slow": slow, "integration": integration}
            assert eval(default, {}, marks) != eval(costly, {}, marks), marks
