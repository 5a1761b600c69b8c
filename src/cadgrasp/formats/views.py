"""Saved views ``view_XXXX.npz`` (``cadgrasp.view`` v1) and real-camera inputs.

Real camera: a 16-bit depth PNG plus a small JSON::

    {"depth_scale": 0.001,                       # metres per PNG unit
     "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],  # pixels
     "T_table_camera": [[...4x4...]]}             # camera pose in the table frame, OpenCV axes

or a point cloud (``.ply`` with x, y, z vertices, or ``.npy`` (N, 3)), in metres, in the table frame
(or in the camera frame with ``T_table_camera`` given).
"""

import io
import json
from pathlib import Path

import numpy as np

from cadgrasp.errors import FormatError
from cadgrasp.formats._io import (
    array_field,
    atomic_write_bytes,
    finite_array,
    read_json,
    read_npz,
    reading,
    require,
    scalar,
)
from cadgrasp.geometry.rotations import check_rotation
from cadgrasp.structures import DepthView, Observation

FORMAT = "cadgrasp.view"
VERSION = 1
MAX_DEPTH_M = 10.0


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
    check_rotation(T[:3, :3], f"{where}: T_table_camera")
    d = view.depth
    if not np.all(np.isfinite(d)):
        raise FormatError(f"{where}: depth has NaN or infinite pixels; store missing depth as 0")
    valid = d[d > 0]
    if valid.size == 0:
        raise FormatError(f"{where}: depth image is empty (no pixel > 0)")
    if np.median(valid) > MAX_DEPTH_M:
        raise FormatError(
            f"{where}: median depth {np.median(valid):.1f} looks like millimetres; depth is in "
            "metres (check depth_scale, e.g. 0.001 for a PNG in mm)"
        )
    if view.segmentation is not None and view.segmentation.shape != d.shape:
        raise FormatError(f"{where}: segmentation shape {view.segmentation.shape} differs from depth {d.shape}")
    return view


def load_camera_depth(png: str | Path, camera_json: str | Path) -> DepthView:
    """A real camera's 16-bit depth PNG and its intrinsics / pose JSON as a ``DepthView``."""
    from PIL import Image

    png, camera_json = Path(png), Path(camera_json)
    if not png.is_file():
        raise FormatError(f"depth image {png} does not exist")
    cam = read_json(camera_json, "camera")
    scale = cam.get("depth_scale")
    if not isinstance(scale, (int, float)) or not 0 < scale < 1:
        raise FormatError(
            f"{camera_json}: 'depth_scale' must be metres per PNG unit in (0, 1), e.g. 0.001 "
            f"for millimetres; got {scale!r}"
        )
    K = finite_array(require(cam, "K", str(camera_json)), (3, 3), f"{camera_json}: K")
    if "T_table_camera" not in cam:
        raise FormatError(
            f"{camera_json}: missing 'T_table_camera' (the camera pose in the table frame, OpenCV "
            "axes, table top at z = 0); cadgrasp needs it to know where the table is"
        )
    T = finite_array(cam["T_table_camera"], (4, 4), f"{camera_json}: T_table_camera")
    try:
        img = Image.open(png)
        img.load()
    except Exception as exc:
        raise FormatError(f"{png}: cannot read image ({exc})") from exc
    if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise FormatError(f"{png}: depth PNG must be 16-bit single-channel, got mode {img.mode!r}")
    depth = np.asarray(img, dtype=np.float64) * float(scale)
    return _validated(DepthView(depth.astype(np.float32), K, T, None, png.name, 0, "camera"), str(png))


def load_point_cloud(path: str | Path, T_table_camera: np.ndarray | None = None) -> Observation:
    """A ``.ply`` / ``.npy`` point cloud [m]; table frame unless ``T_table_camera`` is given."""
    from cadgrasp.formats.meshes import read_ply

    path = Path(path)
    if not path.is_file():
        raise FormatError(f"point cloud {path} does not exist")
    if path.suffix.lower() == ".npy":
        try:
            pts = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise FormatError(f"{path}: cannot read .npy ({exc})") from exc
    elif path.suffix.lower() == ".ply":
        pts, _ = read_ply(path)
    else:
        raise FormatError(f"{path}: point clouds are .ply or .npy files")
    pts = np.asarray(pts, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise FormatError(f"{path}: expected an (N, 3) array of points, got shape {pts.shape}")
    if len(pts) == 0:
        raise FormatError(f"{path}: the point cloud is empty")
    bad = ~np.all(np.isfinite(pts), axis=1)
    if bad.any():
        raise FormatError(f"{path}: {int(bad.sum())} of {len(pts)} points are NaN or infinite; remove them first")
    extent = float((pts.max(0) - pts.min(0)).max())
    if extent > 20.0:
        raise FormatError(f"{path}: the cloud spans {extent:.0f} units, which looks like millimetres; use metres")
    if T_table_camera is not None:
        T = finite_array(T_table_camera, (4, 4), "T_table_camera")
        pts = pts @ T[:3, :3].T + T[:3, 3]
    return Observation(
        pts.astype(np.float32), None if T_table_camera is None else np.asarray(T_table_camera), None, str(path)
    )


def camera_json(K: np.ndarray, T_table_camera: np.ndarray, depth_scale: float = 0.001) -> str:
    """The JSON text that :func:`load_camera_depth` reads."""
    return json.dumps(
        {
            "depth_scale": depth_scale,
            "K": np.asarray(K).tolist(),
            "T_table_camera": np.asarray(T_table_camera).tolist(),
        },
        indent=2,
    )
