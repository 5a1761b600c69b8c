"""Attempt files ``attempts/<scene>.npz`` (format ``cadgrasp.attempts`` v1): one scene's stage-2 particles, each
simulated, with what the camera saw near each IBS; the grasp critic's data. Written by
:mod:`cadgrasp.data.attempts` (which documents the columns), read by the critic's training and benchmark."""

import io
import json
from pathlib import Path

import numpy as np

from cadgrasp.errors import FormatError
from cadgrasp.formats._io import atomic_write_bytes, read_npz, reading, scalar

FORMAT = "cadgrasp.attempts"
VERSION = 1
REQUIRED = (
    "source", "ibs", "particle", "T_table_wrist", "q", "protocol", "strict", "reason_protocol", "reason_strict",
    "grasp_penetration_m", "self_penetration_m", "energy", "cloud_table", "cloud_count", "T_table_ibs", "camera_table",
)  # fmt: skip
FIX = "delete it and rerun `cadgrasp data attempts` on its folder"


def save_attempts(path: str | Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write one scene's attempt columns and ``meta`` (JSON: scene, hand, the grasp file's sha256) atomically."""
    missing = [k for k in REQUIRED if k not in arrays]
    if missing:
        raise FormatError(f"attempts for {path}: missing columns {missing}")
    n = len(arrays["strict"])
    if arrays["T_table_wrist"].shape != (n, 4, 4) or arrays["q"].shape[0] != n:
        raise FormatError(f"attempts for {path}: {n} verdicts but poses {arrays['T_table_wrist'].shape}")
    buf = io.BytesIO()
    np.savez_compressed(
        buf, format=np.array(FORMAT), version=np.array(VERSION), meta=np.array(json.dumps(meta, sort_keys=True)),
        **arrays,
    )  # fmt: skip
    atomic_write_bytes(Path(path), buf.getvalue())


def load_attempts(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """One scene's attempt columns and its meta; a broken, old or foreign file is a ``FormatError`` naming it."""
    path = Path(path)
    fields = read_npz(path, "attempts", FORMAT, (VERSION,), REQUIRED)
    with reading(path, FIX):
        meta = json.loads(scalar(fields, "meta", str, str(path)))
        for k in ("format", "version", "meta"):
            fields.pop(k, None)
        n = len(fields["strict"])
        if fields["T_table_wrist"].shape != (n, 4, 4) or len(fields["cloud_table"]) != len(fields["T_table_ibs"]):
            raise FormatError(f"{path}: inconsistent column shapes; {FIX}")
        if n and int(fields["ibs"].max()) >= len(fields["cloud_table"]):
            raise FormatError(f"{path}: an attempt names an IBS without a stored cloud; {FIX}")
    return fields, meta
