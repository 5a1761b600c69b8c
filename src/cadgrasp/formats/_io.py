"""Shared helpers: atomic writes and field validation with messages that name the fix."""

import json
import math
import struct
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from cadgrasp.atomic import atomic_write_bytes, atomic_write_json, current_umask, new_file_mode
from cadgrasp.errors import CadGraspError, FormatError

__all__ = ["atomic_write_bytes", "atomic_write_json", "current_umask", "new_file_mode"]  # re-exported

MALFORMED = (ValueError, TypeError, IndexError, KeyError, AttributeError, OverflowError, struct.error, EOFError)
"""What parsing malformed content raises in numpy, json and our own indexing (UnicodeDecodeError is a ValueError)."""


def read_json(path: Path, what: str) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{what} file {path} does not exist")
    try:
        obj = json.loads(path.read_bytes())
    except OSError as exc:
        raise FormatError(f"{what} file {path} cannot be read ({exc})") from exc
    except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError
        raise FormatError(f"{what} file {path} is not valid JSON ({exc}); is it corrupt or truncated?") from exc
    if not isinstance(obj, dict):
        raise FormatError(f"{what} file {path}: top level must be a JSON object")
    return obj


@contextmanager
def reading(path: Path | str, fix: str) -> Iterator[None]:
    """The read boundary of a file format: content that breaks parsing in a way no explicit check caught
    becomes a ``FormatError`` naming the file and ``fix``; the project's own errors pass through."""
    try:
        yield
    except CadGraspError:
        raise
    except (*MALFORMED, zipfile.BadZipFile) as exc:
        raise FormatError(f"{path}: malformed content ({type(exc).__name__}: {exc}); {fix}") from exc


def check_format(obj: dict, tag: str, supported: tuple[int, ...], where: str) -> int:
    fmt = obj.get("format")
    if fmt != tag:
        raise FormatError(f"{where}: field 'format' must be {tag!r}, got {fmt!r}; is this the right kind of file?")
    version = obj.get("version")
    if version not in supported:
        raise FormatError(
            f"{where}: {tag} version {version!r} is not supported (this cadgrasp reads {list(supported)}); "
            "regenerate the file or upgrade cadgrasp"
        )
    return int(version)


def require(obj: dict, key: str, where: str) -> Any:
    if not isinstance(obj, dict):
        raise FormatError(f"{where}: expected an object with field {key!r}, got {type(obj).__name__}")
    if key not in obj:
        raise FormatError(f"{where}: missing field {key!r}")
    return obj[key]


def finite_array(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise FormatError(f"{where}: expected numbers of shape {shape}, got {value!r}") from exc
    if arr.shape != shape:
        raise FormatError(f"{where}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise FormatError(f"{where}: contains NaN or infinity")
    return arr


def finite_float(value: Any, where: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FormatError(f"{where}: expected a finite number, got {value!r}")
    if not lo <= value <= hi:
        raise FormatError(f"{where}: {value} is outside [{lo}, {hi}]")
    return float(value)


def read_npz(path: Path, what: str, tag: str, supported: tuple[int, ...], required: tuple[str, ...] = ()) -> dict:
    """Arrays of a versioned ``.npz`` file (no pickles), checked for format, version and required keys."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{what} file {path} does not exist")
    try:
        z = np.load(path, allow_pickle=False)
        fields = {k: z[k] for k in z.files}
    except Exception as exc:
        raise FormatError(f"{path}: cannot read as .npz ({exc}); is it corrupt or truncated?") from exc
    try:
        version = int(fields.get("version", -1))
    except MALFORMED:  # a NaN or infinite version is an OverflowError, a string one a ValueError
        version = -1
    fmt = fields.get("format", "")
    fmt = str(fmt) if isinstance(fmt, np.ndarray) and fmt.dtype.kind == "U" and fmt.ndim == 0 else repr(fmt)
    check_format({"format": fmt, "version": version}, tag, supported, str(path))
    for k in required:
        require(fields, k, str(path))
    return fields


def scalar(fields: dict, key: str, kind: type, where: str, default: Any = None) -> Any:
    """A 0-d npz field as a Python ``int``, ``float``, ``bool`` or ``str``, or ``default`` when absent
    (``None`` default: the field is required)."""
    if key not in fields:
        if default is None:
            raise FormatError(f"{where}: missing field {key!r}")
        return default
    a = fields[key]
    ok = {int: "iub", float: "iuf", bool: "bi", str: "U"}[kind]
    if not isinstance(a, np.ndarray) or a.ndim != 0 or a.dtype.kind not in ok:
        got = f"{a.dtype} {a.shape}" if isinstance(a, np.ndarray) else type(a).__name__
        raise FormatError(f"{where}: field {key!r} must be a single {kind.__name__}, got {got}")
    v = kind(a.item())
    if kind is float and not math.isfinite(v):
        raise FormatError(f"{where}: field {key!r} is {v}; expected a finite number")
    return v


def array_field(fields: dict, key: str, kinds: str, shape: tuple[int | None, ...], where: str) -> np.ndarray:
    """An npz array with a dtype kind in ``kinds`` (numpy kind letters) and ``shape`` (None: any length);
    float arrays must be finite."""
    a = require(fields, key, where)
    if not isinstance(a, np.ndarray) or a.dtype.kind not in kinds:
        raise FormatError(
            f"{where}: field {key!r} has dtype {getattr(a, 'dtype', type(a).__name__)}; expected kind {kinds!r}"
        )
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise FormatError(f"{where}: field {key!r} has shape {a.shape}; expected {want}")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise FormatError(f"{where}: field {key!r} contains NaN or infinity")
    return a
