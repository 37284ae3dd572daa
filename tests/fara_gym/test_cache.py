"""Compiled-kernel caches live in a per-user folder; an unwritable one only costs a warning."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from fara_gym import cache


@pytest.fixture
def fresh(monkeypatch):
    cache.numba_cache_dir.cache_clear()
    yield monkeypatch
    cache.numba_cache_dir.cache_clear()


def test_env_variable_names_the_folder(fresh, tmp_path):
    fresh.setenv(cache.CACHE_ENV, str(tmp_path / "c"))
    assert cache.numba_cache_dir() == tmp_path / "c" / "numba"
    assert (tmp_path / "c" / "numba").is_dir() and list((tmp_path / "c" / "numba").iterdir()) == []


@pytest.mark.parametrize("platform, var, expected", [
    ("linux", "XDG_CACHE_HOME", "{x}/fara-gym"),
    ("linux", None, "{home}/.cache/fara-gym"),
    ("darwin", None, "{home}/Library/Caches/fara-gym"),
    ("win32", "LOCALAPPDATA", "{x}/fara-gym"),
])
def test_platform_default(fresh, tmp_path, platform, var, expected):
    fresh.delenv(cache.CACHE_ENV, raising=False)
    fresh.delenv("XDG_CACHE_HOME", raising=False)
    fresh.delenv("LOCALAPPDATA", raising=False)
    fresh.setattr(sys, "platform", platform)
    fresh.setattr(Path, "home", classmethod(lambda cls: tmp_path / "home"))
    if var:
        fresh.setenv(var, str(tmp_path / "x"))
    want = Path(expected.format(x=tmp_path / "x", home=tmp_path / "home"))
    assert cache.default_cache_root() == want


def test_never_inside_the_package(fresh):
    fresh.delenv(cache.CACHE_ENV, raising=False)
    package = Path(cache.__file__).resolve().parent
    assert package not in cache.default_cache_root().resolve().parents


@pytest.mark.parametrize("where", ["/proc/fara-gym-cache", "{file}", "{file}/below"])
def test_unwritable_folder_warns_once_and_disables_the_cache(fresh, tmp_path, where):
    if where.startswith("/proc") and not Path("/proc/self").exists():
        pytest.skip("no /proc on this platform")
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    fresh.setenv(cache.CACHE_ENV, where.format(file=blocker))
    with pytest.warns(RuntimeWarning, match="not be cached") as record:
        assert cache.numba_cache_dir() is None
        assert cache.numba_cache_dir() is None  # computed once: no second warning
    assert len(record) == 1


def test_kernels_run_uncached_with_one_warning_in_a_fresh_process(tmp_path):
    pytest.importorskip("numba")
    if not Path("/proc/self").exists():
        pytest.skip("no /proc on this platform")
    env = {**os.environ, cache.CACHE_ENV: "/proc/fara-gym-cache", "FARA_GYM_BACKEND": "numba"}
    code = ("import numpy as np, fara_gym.model as m; w = m.RobotModel().mass_matrix(np.zeros((2, 3)));"
            "print('shape', w.shape)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "shape (2, 3, 3)" in proc.stdout
    assert proc.stderr.count("RuntimeWarning") == 1, proc.stderr
