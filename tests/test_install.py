"""A non-editable install of the checkout works from anywhere.

The development environment has ``pip install -e .``, which would hide packaging
mistakes (a module or the URDF missing from the wheel, a path that only resolves in the
checkout). This test builds and installs the project into a throw-away virtual
environment and runs the env from a directory outside the checkout.

It is part of the default suite and takes a few seconds: the venv reuses the installed
dependencies (``--system-site-packages``), and nothing is downloaded (``--no-deps
--no-build-isolation --no-index``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent

SMOKE = r"""
import sys
from pathlib import Path

import fara_gym
import fara_gym.assets
import gymnasium as gym

venv, checkout = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve()
module = Path(fara_gym.__file__).resolve()
urdf = Path(fara_gym.assets.URDF_PATH).resolve()
assert Path(sys.prefix).resolve() == venv, (sys.prefix, venv)
assert module.is_relative_to(venv), f"fara_gym imported from {module}, not the venv"
assert not module.is_relative_to(checkout), module
assert urdf.is_relative_to(venv) and urdf.is_file(), f"URDF resolved to {urdf}"

env = gym.make("FaraAT2-v0")
obs, _ = env.reset(seed=0)
for _ in range(10):
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert not (terminated or truncated)
# time = 10 steps x 1e-3 s, one float64 multiply: exact to an ulp; 1e-12 just means "10 steps"
assert obs.shape == (19,) and abs(info["time"] - 0.01) < 1e-12
env.close()
print("installed-ok", module)
"""


# Top-level folders that are not part of the source (see .gitignore), and, anywhere,
# build/cache by-products.
_TOP_IGNORE = {".git", ".ci", "build", "dist", ".venv", "runs", "results", ".pytest_cache",
               ".hypothesis"}


def _ignore(directory: str, names: list[str]) -> set[str]:
    ignored = {n for n in names if n == "__pycache__" or n.endswith(".egg-info")}
    if Path(directory).resolve() == REPO_ROOT:
        ignored |= {n for n in names if n in _TOP_IGNORE
                    or (n.startswith("out") and (Path(directory) / n).is_dir())}
    return ignored


def _run(cmd: list[str], cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path, Path]:
    """(venv, its python, its site-packages) with the checkout installed non-editable."""
    tmp = tmp_path_factory.mktemp("install")
    venv = tmp / "venv"
    # --without-pip: the venv then uses the base interpreter's pip and setuptools through
    # --system-site-packages. With its own ensurepip copy, that older bundled setuptools
    # (65.x here, no bdist_wheel without `wheel`) would shadow the base one and the
    # --no-build-isolation build would fail; it also saves the ensurepip time.
    try:
        made = _run([sys.executable, "-m", "venv", "--without-pip", "--system-site-packages",
                     str(venv)], cwd=tmp, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"could not create a virtual environment: {exc}")
    python = venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    if made.returncode != 0 or not python.exists():
        pytest.skip(f"could not create a virtual environment: {made.stderr.strip()}")
    if _run([str(python), "-m", "pip", "--version"], cwd=tmp, timeout=60).returncode != 0:
        pytest.skip("pip is not importable from the virtual environment")

    # Build from a copy: pip builds in the source tree, and a build/ left in the checkout
    # would feed stale files into later wheels. The copy is the working tree (including
    # uncommitted changes), without VCS data, caches, or CI/run output.
    src = tmp / "src"
    shutil.copytree(REPO_ROOT, src, ignore=_ignore)

    install = _run([str(python), "-m", "pip", "install", "--no-deps", "--no-build-isolation",
                    "--no-index", "-q", str(src)], cwd=tmp, timeout=120)
    assert install.returncode == 0, install.stdout + install.stderr
    purelib = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                   cwd=tmp, timeout=60)
    assert purelib.returncode == 0, purelib.stderr
    return venv, python, Path(purelib.stdout.strip())


def test_non_editable_install_runs_outside_checkout(installed, tmp_path):
    venv, python, _ = installed
    smoke = _run([str(python), "-c", SMOKE, str(venv), str(REPO_ROOT)], cwd=tmp_path, timeout=120)
    assert smoke.returncode == 0, smoke.stdout + smoke.stderr
    assert "installed-ok" in smoke.stdout


def test_install_ships_every_module_of_the_checkout(installed):
    # [tool.setuptools] lists packages explicitly, so a new subpackage is silently left out
    # of the wheel unless it is added there; the editable install hides that.
    _, _, site = installed
    expected = set()
    for top, installed_as in (("fara_gym", "fara_gym"), ("controllers", "controllers"),
                              ("agents", "agents"), ("urdf", "fara_gym/urdf")):
        root = REPO_ROOT / top
        for path in root.rglob("*"):
            if path.suffix in (".py", ".urdf") and "__pycache__" not in path.parts:
                expected.add(f"{installed_as}/{path.relative_to(root).as_posix()}")
    assert "fara_gym/urdf/fara_at2.urdf" in expected and "fara_gym/env.py" in expected
    missing = sorted(p for p in expected if not (site / p).is_file())
    assert not missing, (f"in the checkout but not in the installed package (add them to "
                         f"[tool.setuptools] packages in pyproject.toml): {missing}")
