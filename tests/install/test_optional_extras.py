"""A core install (no optional extra) collects the whole suite without an error: every test
of an optional package skips (``pytest.importorskip``) instead of failing to import.

The check blocks the extras' packages for a collection run in a fresh interpreter (each
``import`` of one raises ImportError, as on a machine without it), so a module-level
``import torch`` in a test file, or an import of a project module that needs an extra at
import time, is caught on this machine too, where every extra is installed.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

HERE = Path(__file__).resolve().parent  # holds the block_extras plugin


def _collect(tmp_path: Path, tests: Path) -> subprocess.CompletedProcess:
    env = {"PYTHONPATH": f"{HERE}:{ROOT}", "PATH": "/usr/bin:/bin",
           "HOME": str(tmp_path), "FARA_GYM_CACHE_DIR": str(tmp_path / "cache")}
    return subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "block_extras",
                           "-p", "no:cacheprovider", str(tests)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def test_the_suite_collects_without_any_extra(tmp_path):  # one collection run: ~2 s
    run = _collect(tmp_path, ROOT / "tests")
    tail = (run.stdout + run.stderr)[-3000:]
    assert run.returncode == 0, tail
    assert "error" not in run.stdout.lower().splitlines()[-1], tail


def test_the_check_catches_a_module_level_import_of_an_extra(tmp_path):
    # The check itself: a test file importing torch at module level must fail collection.
    bad = tmp_path / "suite" / "test_needs_torch.py"
    bad.parent.mkdir()
    bad.write_text("import torch\n\n\ndef test_x():\n    assert torch\n")
    good = tmp_path / "suite" / "test_skips_torch.py"
    good.write_text("import pytest\n\ntorch = pytest.importorskip('torch')\n\n\ndef test_y():\n    assert torch\n")
    run = _collect(tmp_path, bad.parent)
    assert run.returncode != 0 and "test_needs_torch.py" in run.stdout + run.stderr
    bad.unlink()
    assert _collect(tmp_path, good.parent).returncode in (0, 5)  # skipped at collection: nothing to run


def test_a_blocked_run_blocks_its_subprocesses_too(tmp_path):
    # The blocked pass of .ci/run ran the CLI (and worker pools) as subprocesses with every
    # extra importable, so a command needing an extra unguarded passed there. Now the flag
    # the plugin sets and the sitecustomize beside it block them as well; without the flag
    # the same PYTHONPATH blocks nothing.
    probe = tmp_path / "test_probe.py"
    probe.write_text(
        "import os, subprocess, sys\n\n\n"
        "def test_child():\n"
        "    code = 'import sys; sys.exit(0 if sys.modules.get(\"torch\", 1) is None else 3)'\n"
        "    assert os.environ.get('FARA_GYM_BLOCK_EXTRAS') == '1'\n"
        "    assert subprocess.run([sys.executable, '-c', code]).returncode == 0\n")
    env = {"PYTHONPATH": f"{HERE}:{ROOT}", "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "block_extras", "-p", "no:cacheprovider",
                          str(probe)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, (run.stdout + run.stderr)[-2000:]
    code = "import sys; sys.exit(0 if 'torch' not in sys.modules else 3)"
    plain = subprocess.run([sys.executable, "-c", code], env=env, timeout=60)
    assert plain.returncode == 0  # no flag: sitecustomize blocks nothing
