"""Shared helpers: atomic writes and field validation with messages that name the fix."""

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from cadgrasp.errors import FormatError


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temp file in the same folder, then rename: readers never see a partial file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2) + "\n").encode())


def read_json(path: Path, what: str) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{what} file {path} does not exist")
    try:
        obj = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise FormatError(f"{what} file {path} is not valid JSON ({exc}); is it corrupt or truncated?") from exc
    if not isinstance(obj, dict):
        raise FormatError(f"{what} file {path}: top level must be a JSON object")
    return obj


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
    if key not in obj:
        raise FormatError(f"{where}: missing field {key!r}")
    return obj[key]


def finite_array(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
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
    except (TypeError, ValueError):
        version = -1
    check_format({"format": str(fields.get("format", "")), "version": version}, tag, supported, str(path))
    for k in required:
        require(fields, k, str(path))
    return fields
