"""Saved views ``view_XXXX.npz`` (``cadgrasp.view`` v1).

Real-camera inputs (depth PNG / NPY with a camera JSON, PLY / NPY clouds) are read by :mod:`cadgrasp.camera`.
"""

import io
from pathlib import Path

import numpy as np

from cadgrasp.errors import FormatError
from cadgrasp.formats._io import (
    array_field,
    atomic_write_bytes,
    finite_array,
    read_npz,
    reading,
    scalar,
)
from cadgrasp.geometry.rotations import check_rigid
from cadgrasp.structures import DepthView
from cadgrasp.units import MAX_CAMERA_DISTANCE_M, looks_like_millimetres, millimetres_message

FORMAT = "cadgrasp.view"
VERSION = 1
MAX_DEPTH_M = MAX_CAMERA_DISTANCE_M


def save_view(view: DepthView, path: str | Path) -> None:
    buf = io.BytesIO()
    arrays = {
        "format": np.array(FORMAT),
        "version": np.array(VERSION),
        "depth": view.depth.astype(np.float32),
        "K": view.K,
        "T_table_camera": view.T_table_camera,
        "scene": np.array(view.scene or ""),
        "view_index": np.array(view.view_index),
        "backend": np.array(view.backend),
        "noise": np.array(view.noise),
    }
    if view.segmentation is not None:
        arrays["segmentation"] = view.segmentation.astype(np.int16)
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(Path(path), buf.getvalue())


def load_view(path: str | Path) -> DepthView:
    path = Path(path)
    w = str(path)
    f = read_npz(path, "view", FORMAT, (VERSION,), ("depth", "K", "T_table_camera"))
    with reading(path, "delete it and rerun cadgrasp render (it renders missing views)"):
        seg = array_field(f, "segmentation", "iu", (None, None), w) if "segmentation" in f else None
        return _validated(
            DepthView(
                depth=array_field(f, "depth", "f", (None, None), w),
                K=f["K"],
                T_table_camera=f["T_table_camera"],
                segmentation=seg,
                scene=scalar(f, "scene", str, w, "") or None,
                view_index=scalar(f, "view_index", int, w, 0),
                backend=scalar(f, "backend", str, w, "unknown"),
                noise=scalar(f, "noise", bool, w, False),
            ),
            w,
        )


def _validated(view: DepthView, where: str) -> DepthView:
    if view.depth.ndim != 2:
        raise FormatError(f"{where}: depth must be a 2-D image, got shape {view.depth.shape}")
    finite_array(view.K, (3, 3), f"{where}: K")
    T = finite_array(view.T_table_camera, (4, 4), f"{where}: T_table_camera")
    check_rigid(T, f"{where}: T_table_camera", max_translation_m=MAX_CAMERA_DISTANCE_M)
    d = view.depth
    if not np.all(np.isfinite(d)):
        raise FormatError(f"{where}: depth has NaN or infinite pixels; store missing depth as 0")
    valid = d[d > 0]
    if valid.size == 0:
        raise FormatError(f"{where}: depth image is empty (no pixel > 0)")
    if looks_like_millimetres(float(np.median(valid)), MAX_DEPTH_M):
        what = f"median depth {np.median(valid):.1f}"
        fix = "depth is in metres (check depth_scale, e.g. 0.001 for a PNG in mm)"
        raise FormatError(millimetres_message(where, what, fix))
    if view.segmentation is not None and view.segmentation.shape != d.shape:
        raise FormatError(f"{where}: segmentation shape {view.segmentation.shape} differs from depth {d.shape}")
    return view
