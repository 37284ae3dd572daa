"""Where fara-gym keeps compiled-kernel caches: a per-user folder, never the installed package.

numba's ``cache=True`` writes next to the source file by default, i.e. into
``site-packages/fara_gym/__pycache__``. That fails on a read-only or shared install, and the
files outlive ``pip uninstall``: the folder left behind then shadows a later editable
install as an empty namespace package (``gym.make("fara_gym:...")`` raised NameNotFound).
So the cache lives in the platform's per-user cache folder instead:

- ``FARA_GYM_CACHE_DIR`` if set (the folder itself, used as given);
- else ``$XDG_CACHE_HOME/fara-gym`` (``~/.cache/fara-gym``) on Linux and other POSIX,
  ``~/Library/Caches/fara-gym`` on macOS, ``%LOCALAPPDATA%\\fara-gym`` on Windows.

An unwritable folder is not an error: the kernels then compile at every start, with one
warning saying why.
"""

from __future__ import annotations

import functools
import os
import sys
import tempfile
import warnings
from pathlib import Path

CACHE_ENV = "FARA_GYM_CACHE_DIR"


def default_cache_root() -> Path:
    """The platform's per-user cache folder for fara-gym (not created here)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
    elif sys.platform == "darwin":
        base = Path.home() / "Library" / "Caches"
    else:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "fara-gym"


def _writable_dir(path: Path) -> str | None:
    """None if ``path`` is (made) a folder we can write into, else the reason."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe-"):
            pass
    except OSError as exc:
        return f"{type(exc).__name__}: {exc}"
    return None


@functools.lru_cache(maxsize=None)
def numba_cache_dir() -> Path | None:
    """The folder for numba's cache files, or None (with one warning) if it is unwritable.

    Computed once per process; ``FARA_GYM_CACHE_DIR`` is read then.
    """
    path = default_cache_root() / "numba"
    reason = _writable_dir(path)
    if reason is not None:
        warnings.warn(f"fara-gym: kernel cache folder {path} is not writable ({reason}); "
                      f"compiled kernels will not be cached (set {CACHE_ENV} to a writable "
                      f"folder to cache them)", RuntimeWarning, stacklevel=2)
        return None
    return path
