"""Installs that a stranger makes work from anywhere, in any order, in one venv.

The development environment has an editable install, which would hide packaging mistakes
(a module or the URDF missing from the wheel, a path that only resolves in the
checkout). These tests build a wheel of the working tree and install it, editable and
not, into throw-away virtual environments, then run the env from a folder outside the
checkout.

Nothing here depends on what the base interpreter has installed: the wheel is built by
the interpreter running the suite, with its own setuptools (the ``test`` extra requires
one that builds wheels by itself, >= 70.1), and nothing is downloaded (``--no-deps
--no-build-isolation --no-index``). The throw-away venvs are made ``--without-pip`` and
see the running environment's packages through a ``.pth`` line that names its
site-packages folder (a plain path line: the ``.pth`` files inside that folder, such as
this checkout's own editable install, are not processed), and pip is driven from the
running interpreter with ``--python``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from importlib import metadata
from pathlib import Path

import pytest

# Builds venvs and installs the package into them (11-19 s a test, with the fixtures).
pytestmark = pytest.mark.integration

REPO_ROOT = Path(__file__).resolve().parents[2]

SMOKE = r"""
import sys
from pathlib import Path

import fara_gym
import fara_gym.assets
import gymnasium as gym

venv, checkout, editable = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve(), sys.argv[3] == "1"
module = Path(fara_gym.__file__).resolve()
urdf = Path(fara_gym.assets.URDF_PATH).resolve()
assert Path(sys.prefix).resolve() == venv, (sys.prefix, venv)
home = checkout if editable else venv
assert module.is_relative_to(home), f"fara_gym imported from {module}, not from {home}"
assert urdf.is_relative_to(home) and urdf.is_file(), f"URDF resolved to {urdf}"

env = gym.make("fara_gym:FaraAT2-v0")   # by module path: registers on import
obs, _ = env.reset(seed=0)
for _ in range(10):
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert not (terminated or truncated)
# time = 10 steps x 1e-3 s, one float64 multiply: exact to an ulp; 1e-12 just means "10 steps"
assert obs.shape == (19,) and abs(info["time"] - 0.01) < 1e-12
env.close()
import controllers
assert hasattr(controllers, "METHODS"), controllers.__file__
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


def _run(cmd: list[str], cwd: Path, timeout: float, **env_extra: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env.update(PIP_DISABLE_PIP_VERSION_CHECK="1", **env_extra)
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def _pip(python: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    """pip of the running interpreter acting on the venv of ``python``."""
    return _run([sys.executable, "-m", "pip", "--python", str(python), *args, "-q"],
                cwd=cwd, timeout=180)


def _needs_build_tools() -> None:
    try:
        version = metadata.version("setuptools")
    except metadata.PackageNotFoundError:
        pytest.skip("setuptools is not installed in the running environment (the test extra "
                    "brings it)")
    if tuple(int(x) for x in version.split(".")[:2]) < (70, 1):
        pytest.skip(f"setuptools {version} < 70.1 cannot build a wheel without the 'wheel' "
                    f"package; install the test extra (pip install -e '.[test]')")
    pip = _run([sys.executable, "-m", "pip", "--version"], cwd=REPO_ROOT, timeout=60)
    if pip.returncode != 0:
        pytest.skip("pip is not importable from the running interpreter")


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """A copy of the working tree (uncommitted changes included, without VCS data, caches
    or run output): pip builds in the source tree, and a build/ left in the checkout would
    feed stale files into later wheels."""
    _needs_build_tools()
    src = tmp_path_factory.mktemp("src") / "fara-gym"
    shutil.copytree(REPO_ROOT, src, ignore=_ignore, symlinks=True)
    return src


def _venv(root: Path) -> tuple[Path, Path, Path]:
    """(venv, its python, its site-packages): empty but for a path line to our packages."""
    venv = root / "venv"
    try:
        made = _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=root, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"could not create a virtual environment: {exc}")
    python = venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    if made.returncode != 0 or not python.exists():
        pytest.skip(f"could not create a virtual environment: {made.stderr.strip()}")
    site = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                cwd=root, timeout=60)
    assert site.returncode == 0, site.stderr
    purelib = Path(site.stdout.strip())
    # The dependencies (gymnasium, pybullet, numpy, ...) come from the running environment.
    (purelib / "_fara_gym_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return venv, python, purelib


def _smoke(venv: Path, python: Path, src: Path, editable: bool, cwd: Path) -> None:
    smoke = _run([str(python), "-c", SMOKE, str(venv), str(src), "1" if editable else "0"],
                 cwd=cwd, timeout=180)
    assert smoke.returncode == 0, smoke.stdout + smoke.stderr
    assert "installed-ok" in smoke.stdout


@pytest.fixture(scope="module")
def installed(source, tmp_path_factory) -> tuple[Path, Path, Path]:
    """(venv, its python, its site-packages) with the checkout installed non-editable."""
    venv, python, purelib = _venv(tmp_path_factory.mktemp("install"))
    install = _pip(python, "install", "--no-deps", "--no-build-isolation", "--no-index",
                   str(source), cwd=venv.parent)
    assert install.returncode == 0, install.stdout + install.stderr
    return venv, python, purelib


def test_non_editable_install_runs_outside_checkout(installed, source, tmp_path):
    venv, python, _ = installed
    _smoke(venv, python, source, editable=False, cwd=tmp_path)


def test_install_ships_every_module_of_the_checkout(installed):
    # [tool.setuptools] lists packages explicitly, so a new subpackage is silently left out
    # of the wheel unless it is added there; the editable install hides that.
    _, _, site = installed
    expected = set()
    for top, installed_as in (("fara_gym", "fara_gym"), ("controllers", "controllers"),
                              ("agents", "agents"), ("fara_app", "fara_app"),
                              ("urdf", "fara_gym/urdf")):
        root = REPO_ROOT / top
        for path in root.rglob("*"):
            if (path.suffix in (".py", ".urdf") and "__pycache__" not in path.parts
                    and not (top == "fara_gym" and path.relative_to(root).parts[0] == "urdf")):
                expected.add(f"{installed_as}/{path.relative_to(root).as_posix()}")
    assert "fara_gym/urdf/fara_at2.urdf" in expected and "fara_gym/env.py" in expected
    missing = sorted(p for p in expected if not (site / p).is_file())
    assert not missing, (f"in the checkout but not in the installed package (add them to "
                         f"[tool.setuptools] packages in pyproject.toml): {missing}")


def test_compiled_kernels_never_write_into_the_installed_package(installed, tmp_path):
    # numba's cache=True writes beside the source by default; those files outlived
    # `pip uninstall` and the folder left behind shadowed the next editable install.
    pytest.importorskip("numba")
    venv, python, site = installed
    cache = tmp_path / "cache"
    run = _run([str(python), "-c",
                "import gymnasium as gym, controllers; env = gym.make('fara_gym:FaraAT2-v0');"
                "o, _ = env.reset(seed=0); p = controllers.AFxTSMC.from_env(env);"
                "[env.step(p.predict(o)[0]) for _ in range(3)]; print('ran')"],
               cwd=tmp_path, timeout=300, FARA_GYM_CACHE_DIR=str(cache), FARA_GYM_BACKEND="numba")
    assert run.returncode == 0 and "ran" in run.stdout, run.stdout + run.stderr
    in_package = [p for top in ("fara_gym", "controllers", "agents")
                  for p in (site / top).rglob("*") if p.suffix in (".nbi", ".nbc")]
    assert not in_package, in_package
    assert list(cache.rglob("*.nbi")), "the kernels were not cached in FARA_GYM_CACHE_DIR"


def test_readme_install_order_in_one_venv_editable_after_non_editable(source, tmp_path):
    # The README's line 1 installs non-editable and runs the kernels; line 2 then installs
    # editable into the same venv. Any folder that the uninstall leaves behind in
    # site-packages (here made on purpose, as numba's cache files once did) must not
    # shadow the editable package, and installing non-editable again must work too.
    venv, python, site = _venv(tmp_path)
    args = ("install", "--no-deps", "--no-build-isolation", "--no-index")
    step = _pip(python, *args, str(source), cwd=tmp_path)
    assert step.returncode == 0, step.stdout + step.stderr
    _smoke(venv, python, source, editable=False, cwd=tmp_path)
    step = _pip(python, "uninstall", "-y", "fara-gym", cwd=tmp_path)
    assert step.returncode == 0, step.stdout + step.stderr
    for top in ("fara_gym", "controllers", "agents"):
        stale = site / top / "__pycache__"
        stale.mkdir(parents=True, exist_ok=True)
        (stale / "left-behind.nbi").write_bytes(b"stale")
    step = _pip(python, *args, "-e", str(source), cwd=tmp_path)
    assert step.returncode == 0, step.stdout + step.stderr
    _smoke(venv, python, source, editable=True, cwd=tmp_path)
    # ... and back: a non-editable install over the editable one (pip uninstalls it).
    step = _pip(python, *args, str(source), cwd=tmp_path)
    assert step.returncode == 0, step.stdout + step.stderr
    _smoke(venv, python, source, editable=False, cwd=tmp_path)
