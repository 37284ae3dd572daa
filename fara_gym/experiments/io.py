"""Files that prove what they are: atomic writes (a kill at any moment leaves the old file
or the new one, never a torn one), content hashes, stale-temporary cleanup, a folder lock,
and the one way every command writes its output folder (``writing``, ``staged``):

- ``writing(folder, what, outputs, folders)``: the obstacles (an output name taken by a
  folder, a subfolder name taken by a file) are refused first, creating nothing; then the
  folder is locked (a second writer fails at once), a publish interrupted by a kill is
  completed, stale temporaries are removed, and bytes are written to probe the disk. An
  error inside that is really the file system's (a full disk under a library that hides
  the ``OSError``) is raised as an ``OSError`` naming the folder.
- ``staged(folder, last=...)``: the files of one run are written into a temporary folder
  and published together: the temporary folder is renamed to ``.publish-ready`` (the
  commit), then its files are moved into place, ``last`` (the manifest) last. A kill
  before the commit leaves the old files; after it, the next writer (or ``recover``)
  completes the move, so the folder holds one run's files, never two runs' mixed.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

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


LOCK = ".lock"
READY = ".publish-ready"  # a committed publish (see ``staged``)
STAGE_PREFIX = ".publish."  # a publish being written: ".publish.<random>.tmp"
ORDER = ".order.json"  # inside a staged folder: the names to move, in order, and to remove


class FolderInUse(ValueError):
    """Another process holds the output folder's lock."""


def _lock_fd(folder: Path, what: str) -> int:
    import fcntl

    while True:
        fd = os.open(folder / LOCK, os.O_RDWR | os.O_CREAT, 0o666 & ~_UMASK)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise FolderInUse(f"{folder} is in use by another fara-gym command (it holds "
                              f"{folder}/{LOCK}); wait for it or choose another --out") from None
        try:  # the lock file still the one at that name (a finishing writer may remove it)
            if os.fstat(fd).st_ino == os.stat(folder / LOCK).st_ino:
                return fd
        except FileNotFoundError:
            pass
        os.close(fd)


@contextlib.contextmanager
def folder_lock(folder: str | Path, what: str) -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` (``.lock`` inside it) or raise ``ValueError``
    at once if another process holds it: two writers in one folder would mix their files.
    The kernel releases the lock when the holder dies, even by SIGKILL. A folder created
    here and left holding nothing but the lock file is removed again."""
    folder = Path(folder)
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl  # noqa: F401
    except ImportError:  # pragma: no cover - not POSIX: no lock
        yield
        return
    fd = _lock_fd(folder, what)
    try:
        yield
    finally:
        try:
            if created and {p.name for p in folder.iterdir()} <= {LOCK}:
                (folder / LOCK).unlink(missing_ok=True)
                folder.rmdir()
        except OSError:
            pass
        os.close(fd)


# ---------------------------------------------------------------- one way to write a folder
def obstacles(folder: str | Path, outputs: Iterable[str] = (), folders: Iterable[str] = ()) -> None:
    """Refuse (``ValueError``) what would stop the writes only after the work: ``folder``
    or a subfolder in ``folders`` (or an output's parent) that is a file, an output name in
    ``outputs`` taken by a folder. Reads only."""
    from fara_gym.validation import ValidationError, check_output_dir

    folder = check_output_dir("--out", folder)
    parents = {str(Path(o).parent) for o in outputs if str(Path(o).parent) != "."}
    for sub in sorted(set(folders) | parents):
        p = folder / sub
        if p.exists() and not p.is_dir():
            raise ValidationError(f"--out {str(folder)!r}: {p} is a file, not a folder; "
                                  f"remove it or choose another --out")
    for name in outputs:
        p = folder / name
        if p.is_dir() and not p.is_symlink():
            raise ValidationError(f"--out {str(folder)!r}: {p} is a folder, where this command "
                                  f"writes a file; remove it or choose another --out")


def probe(folder: str | Path, nbytes: int | None = None) -> None:
    """Write and delete real bytes in ``folder`` (``fara_gym.validation.write_probe``):
    ``OSError`` naming the folder if the disk is full or refuses writes."""
    from fara_gym.validation import PROBE_BYTES, write_probe

    write_probe(folder, PROBE_BYTES if nbytes is None else nbytes)


@contextlib.contextmanager
def writing(folder: str | Path, what: str, outputs: Iterable[str] = (),
            folders: Iterable[str] = ()) -> Iterator[Path]:
    """The output folder of one command, ready to write (see the module's docstring)."""
    if "\0" in str(folder):
        raise ValueError(f"--out must be a path without a NUL character, got {str(folder)!r}")
    folder = Path(folder).expanduser()
    outputs, folders = tuple(outputs), tuple(folders)
    obstacles(folder, outputs, folders)
    with folder_lock(folder, what):
        recover(folder)
        probe(folder)
        try:
            yield folder
        except OSError as exc:
            if exc.filename is None:  # the folder written is the path to name
                raise OSError(exc.errno, exc.strerror or str(exc), str(folder)) from exc
            raise
        except (ValueError, KeyboardInterrupt, SystemExit):
            raise
        except Exception as exc:  # a library that hid the file system's OSError
            try:
                probe(folder)
            except OSError as os_exc:
                raise os_exc from exc
            raise


def recover(folder: str | Path) -> list[str]:
    """Complete a publish that a kill interrupted after its commit, delete uncommitted
    ones and stale ``atomic_write`` temporaries (call it only while holding the lock)."""
    import shutil

    folder = Path(folder)
    if (folder / READY).is_dir():
        if (folder / READY / ORDER).is_file():
            _move_into_place(folder / READY, folder)
        else:  # killed while removing the emptied folder: every file was moved
            shutil.rmtree(folder / READY, ignore_errors=True)
    removed = remove_stale_temporaries(folder)
    for p in folder.glob(f"{STAGE_PREFIX}*{TMP_SUFFIX}"):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p.name)
    return removed


def _move_into_place(ready: Path, folder: Path) -> None:
    """Move a committed publish's files into ``folder`` in their order (idempotent: a file
    already moved is skipped, so a kill during the move is completed by calling it again)."""
    import shutil

    order = json.loads((ready / ORDER).read_text())
    *first, last = order["files"]
    for name in first:
        _replace(ready / name, folder / name)
    for name in order["remove"]:
        target = folder / name
        if target.is_file() or target.is_symlink():
            target.unlink()
    _replace(ready / last, folder / last)
    shutil.rmtree(ready)


def _replace(src: Path, dst: Path) -> None:
    if src.exists():
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dst)


class Stage:
    """A temporary folder whose files ``staged`` publishes together."""

    def __init__(self, path: Path):
        self.path = path
        self.remove: list[str] = []  # names to delete from the folder in the same publish

    def __truediv__(self, name: str) -> Path:
        return self.path / name


@contextlib.contextmanager
def staged(folder: str | Path, last: str) -> Iterator[Stage]:
    """Yield a ``Stage`` (a new temporary folder inside ``folder``); when the block ends,
    publish every file written into it, ``last`` last (the file that describes the others),
    and delete ``stage.remove``. On an error or a kill nothing is published and the
    temporary folder is removed (now, or by the next ``recover``). Hold the lock."""
    import shutil

    folder = Path(folder)
    recover(folder)  # an earlier publish into it, committed and interrupted: completed first
    stage = Stage(Path(tempfile.mkdtemp(dir=folder, prefix=STAGE_PREFIX, suffix=TMP_SUFFIX)))
    try:
        yield stage
        names = sorted(str(p.relative_to(stage.path)) for p in stage.path.rglob("*") if p.is_file())
        if last not in names:
            raise RuntimeError(f"staged publish of {folder} lacks its last file {last}")
        names = [n for n in names if n != last] + [last]
        write_json(stage.path / ORDER, {"files": names, "remove": stage.remove})
        _fsync_tree(stage.path)
        os.rename(stage.path, folder / READY)  # the commit
    except BaseException:
        shutil.rmtree(stage.path, ignore_errors=True)
        raise
    _move_into_place(folder / READY, folder)


def _fsync_tree(path: Path) -> None:
    for p in [*path.rglob("*"), path]:
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def file_digests(folder: str | Path, names: Iterable[str]) -> dict[str, str]:
    """SHA-256 of each file ``names`` in ``folder`` (for a manifest written last)."""
    return {n: sha256((Path(folder) / n).read_bytes()) for n in names}


def os_error_line(exc: OSError, where: str | Path | None = None) -> str:
    """One line for a file-system error: the path (the error's own, else ``where``) and
    the operating system's reason, e.g. ``out/model.zip: No space left on device``."""
    reason = exc.strerror or (os.strerror(exc.errno) if exc.errno else "") or str(exc) \
        or type(exc).__name__
    path = exc.filename if exc.filename is not None else where
    if exc.filename is not None and exc.filename2 is not None:
        path = f"{exc.filename} -> {exc.filename2}"
    return " ".join((f"{path}: {reason}" if path is not None else reason).split())


def script_main(prog: str, main: Callable[[], int | None]) -> int:
    """Run a script's ``main``: bad input (``ValueError``) and any ``OSError`` become one
    line on stderr and exit status 2, as in the ``fara-gym`` command line
    (``FARA_GYM_DEBUG=1``: the traceback instead)."""
    import sys

    try:
        return main() or 0
    except (ValueError, OSError) as exc:
        if os.environ.get("FARA_GYM_DEBUG"):
            raise
        line = os_error_line(exc) if isinstance(exc, OSError) else str(exc)
        print(f"{prog}: error: {' '.join(line.split())}", file=sys.stderr)
        return 2
