"""scripts/cross_cpu.py: the reproduction under each CPU target, into one JSON file."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _load():
    spec = importlib.util.spec_from_file_location("cross_cpu", ROOT / "scripts" / "cross_cpu.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_numbers_keep_the_sections_and_drop_wall_times():
    cross = _load()
    results = {"config": {"seed": 0}, "wall_time_s": 3.0,
               "example2": {"methods": {"A1": {"rmse_steady": [1.0, 2.0, 3.0], "wall_time_s": 1.0}}}}
    assert cross._numbers(results) == {"example2": {"methods": {"A1": {"rmse_steady": [1.0, 2.0, 3.0]}}}}


def test_every_target_changes_only_environment_settings_the_libraries_read():
    cross = _load()
    assert cross.TARGETS["host"] == {}
    assert {k for t in cross.TARGETS.values() for k in t} == {"OPENBLAS_CORETYPE", "GLIBC_TUNABLES"}
    assert cross.TARGETS["both"] == {**cross.TARGETS["openblas_sandybridge"], **cross.TARGETS["libm_generic"]}


@pytest.mark.slow  # two 2 s reproductions in subprocesses, and one in process
def test_the_host_target_is_this_machines_reproduction(tmp_path, monkeypatch):
    from fara_app.reproduce import reproduce

    cross = _load()
    monkeypatch.setattr(cross, "TARGETS", {k: cross.TARGETS[k] for k in ("host", "libm_generic")})
    monkeypatch.setattr(cross, "PLANTS", ("identified",))
    out = tmp_path / "cross.json"
    assert cross.main(["--out", str(out), "--duration", "2"]) == 0
    record = json.loads(out.read_text())
    assert record["duration_s"] == 2.0 and set(record["runs"]["identified"]) == {"host", "libm_generic"}
    here = reproduce(tmp_path / "here", duration_s=2.0, jobs=1, figures=False, plant="identified")
    # The same machine, the same settings: bit for bit.
    assert record["runs"]["identified"]["host"] == cross._numbers(here)
    assert not list(tmp_path.glob("*.tmp"))
