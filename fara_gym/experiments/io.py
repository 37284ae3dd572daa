"""Files that prove what they are: atomic writes (a kill at any moment leaves the old file
or the new one, never a torn one), content hashes, stale-temporary cleanup and a folder lock."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator

_UMASK = os.umask(0)
os.umask(_UMASK)
TMP_SUFFIX = ".tmp"  # atomic_write's temporaries: ".<name>.<random>.tmp" beside the target


def atomic_write(path: str | Path, write: Callable[[Any], None], binary: bool = False) -> None:
    """Call ``write(file)`` on a temporary file beside ``path``, then rename it over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
    try:
        with os.fdopen(fd, "wb" if binary else "w") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual file mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_bytes(path: str | Path, data: bytes) -> None:
    atomic_write(path, lambda f: f.write(data), binary=True)


def write_json(path: str | Path, data: Any) -> None:
    atomic_write(path, lambda f: json.dump(data, f, indent=2, sort_keys=False))


def write_text(path: str | Path, text: str) -> None:
    atomic_write(path, lambda f: f.write(text))


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def json_digest(data: Any) -> str:
    """SHA-256 of a JSON document in canonical form (sorted keys, no spaces): the same for
    the same content however it was indented, different if any number changed."""
    return sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode())


def remove_stale_temporaries(folder: str | Path) -> list[str]:
    """Delete the temporaries that a killed ``atomic_write`` left in ``folder`` (call it
    only while holding the folder's lock: a live writer's temporary looks the same)."""
    removed = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    for p in folder.glob(f".*{TMP_SUFFIX}"):
        if p.is_file():
            p.unlink(missing_ok=True)
            removed.append(p.name)
    return removed


@contextlib.contextmanager
def folder_lock(folder: str | Path, what: str) -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` (``.lock`` inside it) or raise ``ValueError``
    at once if another process holds it: two writers in one folder would mix their files.
    The kernel releases the lock when the holder dies, even by SIGKILL."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock, as before
        yield
        return
    fd = os.open(folder / ".lock", os.O_RDWR | os.O_CREAT, 0o666 & ~_UMASK)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(f"{folder} is in use by another {what} (it holds {folder}/.lock); "
                             f"wait for it or choose another --out") from None
        yield
    finally:
        os.close(fd)
