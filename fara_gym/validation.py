"""One validation layer for every entry point: env options, reset options, CLI flags,
configs and saved folders read back.

Types are checked strictly, because a lenient conversion turns a typo into a silently
wrong experiment: a bool is ``True``/``False`` (or a numpy bool) and nothing else —
``"no"``, ``"False"``, ``nan``, ``[0, 0, 0]`` and ``1`` are refused; a number is an
``int``/``float``/numpy number, never a string or a bool. Every error is a
``ValueError`` that names the field, the value given and the valid range or choices, and
every check runs before any work (no simulator, no file, no process started).
"""

from __future__ import annotations

import math
import numbers
import os
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

SEED_MAX = 2**32 - 1  # numpy's SeedSequence/Generator accept seeds in [0, 2**32 - 1] here


class ValidationError(ValueError):
    """Bad input: the message names the field, the value and what is valid."""


def _num_text(x: float) -> str:
    """A bound as text: an integer as an integer (4294967295, not 4.29497e+09)."""
    if isinstance(x, numbers.Integral) or (isinstance(x, float) and x.is_integer() and abs(x) < 1e16):
        return str(int(x))
    return f"{x:g}"


def _range_text(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    lo = "-inf" if low is None else _num_text(low)
    hi = "inf" if high is None else _num_text(high)
    return f"{'(' if low_open or low is None else '['}{lo}, {hi}{')' if high_open or high is None else ']'}"


def is_number(value: Any) -> bool:
    """A real number (Python or numpy), not a bool: bool is an int subclass, but a flag is not a number."""
    return (isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)))


def check_bool(name: str, value: Any) -> bool:
    """``value`` if it is ``True``/``False`` (Python or numpy); ``ValidationError`` otherwise."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise ValidationError(f"{name} must be True or False, got {value!r}")


def _as_float(value: Any) -> float:
    """``float(value)``, but an integer too large for a float (10**400) is +-inf (then
    refused as not finite, with the field's range) instead of an ``OverflowError``."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def check_number(name: str, value: Any, low: float | None = None, high: float | None = None,
                 low_open: bool = False, high_open: bool = False) -> float:
    """A finite real number in the given range (``low_open``: ``low`` itself excluded)."""
    valid = "" if low is None and high is None else f" in {_range_text(low, high, low_open, high_open)}"
    if not is_number(value):
        raise ValidationError(f"{name} must be a number{valid}, got {value!r:.120}")
    x = _as_float(value)
    if (not math.isfinite(x) or (low is not None and (x <= low if low_open else x < low))
            or (high is not None and (x >= high if high_open else x > high))):
        raise ValidationError(f"{name} must be a finite number{valid}, got {value!r}")
    return x


def check_int(name: str, value: Any, low: int | None = None, high: int | None = None) -> int:
    """An integer (not a bool, not a float with a fraction, not a string) in [low, high]."""
    valid = _range_text(low, high, False, False)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral,)):
        raise ValidationError(f"{name} must be an integer in {valid}, got {value!r}")
    x = int(value)
    if (low is not None and x < low) or (high is not None and x > high):
        raise ValidationError(f"{name} must be an integer in {valid}, got {value!r}")
    return x


def check_seed(name: str, value: Any) -> int:
    """A reset seed: an integer in [0, 2**32 − 1]."""
    return check_int(name, value, 0, SEED_MAX)


def check_optional_seed(name: str, value: Any) -> int | None:
    """``None`` (draw fresh entropy) or a reset seed in [0, 2**32 − 1]."""
    return None if value is None else check_seed(name, value)


def check_sign(name: str, value: Any) -> float:
    """-1 or +1 as a number (not a bool) → float."""
    x = check_number(name, value)
    if x not in (-1.0, 1.0):
        raise ValidationError(f"{name} must be -1 or 1, got {value!r}")
    return x


def check_length(name: str, value: Any, n: int, what: str = "values") -> list:
    """A sequence (not a string or mapping) of exactly ``n`` items → list."""
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Iterable):
        raise ValidationError(f"{name} must be {n} {what}, got {value!r}")
    items = list(value)
    if len(items) != n:
        raise ValidationError(f"{name} must be {n} {what}, got {len(items)}: {value!r}")
    return items


def check_vector3(name: str, value: Any, low: float | None = None, high: float | None = None,
                  low_open: bool = False) -> NDArray:
    """A scalar (broadcast to 3) or a sequence/array of 3 finite numbers in range → (3,) float64."""
    valid = _range_text(low, high, low_open, False)
    what = f"{name} must be a number or 3 numbers in {valid}"
    if isinstance(value, (str, bytes, Mapping)):
        raise ValidationError(f"{what}, got {value!r}")
    if is_number(value):
        items: list[Any] = [value] * 3
    elif isinstance(value, np.ndarray):
        if value.shape != (3,) or value.dtype.kind not in "iuf":
            raise ValidationError(f"{what}, got an array of shape {value.shape} and dtype {value.dtype}")
        items = list(value)
    elif isinstance(value, Iterable):
        items = list(value)
        if len(items) != 3:
            raise ValidationError(f"{what}, got {len(items)} values: {value!r}")
    else:
        raise ValidationError(f"{what}, got {value!r}")
    for x in items:
        if not is_number(x):
            raise ValidationError(f"{what}, got {value!r} (element {x!r} is not a number)")
    arr = np.array([_as_float(x) for x in items], dtype=np.float64)
    bad = ~np.isfinite(arr)
    if low is not None:
        bad |= arr <= low if low_open else arr < low
    if high is not None:
        bad |= arr > high
    if bad.any():
        raise ValidationError(f"{what}, got {value!r}")
    return arr


def check_real_array(name: str, value: Any, shape: tuple[int, ...], what: str = "") -> NDArray:
    """``value`` as a C-contiguous float64 array of ``shape``: real numbers only — a
    complex (its imaginary part would be dropped), string, bool or object array is refused,
    as is any other shape. Finiteness is the caller's to check."""
    text = "x".join(map(str, shape))
    valid = what or f"a real numeric array of shape ({text.replace('x', ', ')}{',' if len(shape) == 1 else ''})"
    if isinstance(value, (str, bytes, Mapping)):
        raise ValidationError(f"{name} must be {valid}, got {value!r:.120}")
    try:
        a = np.asarray(value)
    except (TypeError, ValueError, OverflowError):
        raise ValidationError(f"{name} must be {valid}, got {value!r:.120}") from None
    if a.dtype.kind not in "iuf":
        text = " ".join(repr(value).split())
        raise ValidationError(f"{name} must be {valid}, got an array of dtype {a.dtype}: {text:.120}")
    if a.shape != tuple(shape):
        raise ValidationError(f"{name} must be {valid}, got shape {a.shape}")
    return np.ascontiguousarray(a, dtype=np.float64)


def check_observations(name: str, value: Any, width: int) -> NDArray:
    """One observation (width,) or a batch (n, width) of real numbers, all finite, as a
    C-contiguous float64 array of the same shape; ``ValidationError`` naming ``name``, the
    expected shape and what was given (a string, a mapping, a complex or object array,
    another length, NaN)."""
    valid = f"a real array of shape ({width},) or (n_envs, {width})"
    if type(value) is np.ndarray and value.dtype == np.float64:
        a = np.ascontiguousarray(value)
    else:
        if isinstance(value, (str, bytes, Mapping)):
            raise ValidationError(f"{name} must be {valid}, got {type(value).__name__} {value!r:.80}")
        try:
            a = np.asarray(value)
        except (TypeError, ValueError, OverflowError):
            raise ValidationError(f"{name} must be {valid}, got {' '.join(repr(value).split()):.80}") from None
        if a.dtype.kind not in "iuf":
            raise ValidationError(f"{name} must be {valid}, got an array of dtype {a.dtype}")
        a = np.ascontiguousarray(a, dtype=np.float64)
    if a.ndim not in (1, 2) or a.shape[-1] != width:
        raise ValidationError(f"{name} must be {valid}, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValidationError(f"{name} contains NaN or inf")
    return a


def check_choice(name: str, value: Any, choices: Iterable[Any]) -> Any:
    """``value`` if it is one of ``choices`` (same type: ``1`` is not ``"1"``, nor ``True``)."""
    choices = tuple(choices)
    if not any(value is c or (type(value) is type(c) and value == c) for c in choices):
        raise ValidationError(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def check_keys(name: str, mapping: Any, allowed: Iterable[str], required: Iterable[str] = ()) -> dict:
    """``mapping`` is a dict whose keys are all in ``allowed`` and include ``required``."""
    allowed, required = sorted(allowed), sorted(required)
    if not isinstance(mapping, Mapping):
        raise ValidationError(f"{name} must be a mapping with keys from {allowed}, "
                              f"got {type(mapping).__name__} {mapping!r:.80}")
    unknown = sorted(str(k) for k in mapping if k not in allowed)
    if unknown:
        raise ValidationError(f"{name}: unknown key(s) {unknown}; valid: {allowed}")
    missing = [k for k in required if k not in mapping]
    if missing:
        raise ValidationError(f"{name}: missing key(s) {missing}")
    return dict(mapping)


def check_unique(name: str, values: Iterable[Any]) -> list:
    """The values, refusing any repeated one (a duplicate would run or be written twice)."""
    seen: list = []
    for v in values:
        if v in seen:
            raise ValidationError(f"{name} lists {v!r} more than once")
        seen.append(v)
    return seen


def check_output_dir(name: str, path: Any) -> Path:
    """A folder that can be written: it exists as a writable folder, or it can be created
    in the nearest existing ancestor, which must be a writable folder. Creates nothing."""
    if not isinstance(path, (str, os.PathLike)) or str(path).strip() == "":
        raise ValidationError(f"{name} must be a folder path, got {path!r}")
    p = Path(path).expanduser()
    probe = p
    while not probe.exists():
        if probe.is_symlink():  # a dangling symlink: mkdir would fail on it
            raise ValidationError(f"{name} {str(p)!r}: {probe} is a broken symbolic link")
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        what = "is a file, not a folder" if probe == p else f"cannot be created: {probe} is a file"
        raise ValidationError(f"{name} {str(p)!r} {what}")
    what = "is not writable" if probe == p else f"cannot be created: {probe} is not writable"
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValidationError(f"{name} {str(p)!r} {what}")
    # os.access trusts permission bits; a read-only mount, a pseudo file system or (for
    # root) nothing at all may still refuse, and a full disk takes an empty file. Write
    # and delete real bytes to know.
    try:
        write_probe(probe)
    except OSError as exc:
        raise ValidationError(f"{name} {str(p)!r} {what} ({exc.strerror})") from None
    return p


PROBE_BYTES = 64 * 1024  # a full disk refuses this much; an empty file it would take


def write_probe(folder: str | Path, nbytes: int = PROBE_BYTES) -> None:
    """Write, sync and delete ``nbytes`` in ``folder``; ``OSError`` (naming ``folder``)
    if the file system refuses: read-only, full, or not a folder at all."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".probe.", suffix=".tmp")
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(folder)) from None
    try:
        view = memoryview(bytes(nbytes))
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(folder)) from None
    finally:
        os.close(fd)
        Path(tmp).unlink(missing_ok=True)

