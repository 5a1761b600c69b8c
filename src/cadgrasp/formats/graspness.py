"""Graspness label files ``graspness/<scene>/view_XXXX.npz`` (format ``cadgrasp.graspness`` v1); see
``docs/formats.md`` and :mod:`cadgrasp.data.graspness` for the rule that computes them."""

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cadgrasp.errors import FormatError
from cadgrasp.formats._io import atomic_write_bytes, read_npz, reading, scalar

FORMAT = "cadgrasp.graspness"
VERSION = 1


@dataclass
class GraspnessLabel:
    """Per-pixel labels of one view, with what they were computed from."""

    graspness: np.ndarray
    """(H, W) float32 g >= 0."""
    objectness: np.ndarray
    """(H, W) bool, the view's segmentation > 0."""
    num_grasps: int
    surface_seed: int
    surface_points: int = 1000
    decay_per_m: float = 150.0
    transfer_radius_m: float = 0.015
    grasps_sha256: str = ""
    view_sha256: str = ""
    scene_sha256: str = ""
    scene: str = ""
    view: str = ""


def save_graspness(path: str | Path, label: GraspnessLabel) -> None:
    if label.graspness.shape != label.objectness.shape or label.graspness.ndim != 2:
        raise FormatError(
            f"graspness {label.graspness.shape} and objectness {label.objectness.shape} must be one (H, W) shape"
        )
    arrays = {
        "format": np.array(FORMAT),
        "version": np.array(VERSION),
        "graspness": label.graspness.astype(np.float32),
        "objectness": label.objectness.astype(bool),
        "num_grasps": np.array(int(label.num_grasps)),
        "surface_seed": np.array(int(label.surface_seed)),
        "surface_points": np.array(int(label.surface_points)),
        "decay_per_m": np.array(float(label.decay_per_m)),
        "transfer_radius_m": np.array(float(label.transfer_radius_m)),
        "grasps_sha256": np.array(label.grasps_sha256),
        "view_sha256": np.array(label.view_sha256),
        "scene_sha256": np.array(label.scene_sha256),
        "scene": np.array(label.scene),
        "view": np.array(label.view),
    }
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(Path(path), buf.getvalue())


_FIELDS = (
    "graspness",
    "objectness",
    "num_grasps",
    "surface_seed",
    "surface_points",
    "decay_per_m",
    "transfer_radius_m",
    "grasps_sha256",
    "view_sha256",
    "scene_sha256",
    "scene",
    "view",
)


def load_graspness(path: str | Path) -> GraspnessLabel:
    path = Path(path)
    f = read_npz(path, "graspness label", FORMAT, (VERSION,), _FIELDS)
    fix = "delete it and rerun compute_dataset_graspness (it recomputes missing labels)"
    g, o = f["graspness"], f["objectness"]
    if g.ndim != 2 or g.shape != o.shape or g.dtype.kind != "f" or o.dtype != bool:
        raise FormatError(
            f"{path}: expected float (H, W) graspness and bool objectness of the same shape, got "
            f"{g.dtype} {g.shape} and {o.dtype} {o.shape}; {fix}"
        )
    if not np.all(np.isfinite(g)) or (g < 0).any():
        raise FormatError(f"{path}: graspness has negative, NaN or infinite pixels; {fix}")
    if (g[~o] != 0).any():
        raise FormatError(f"{path}: non-object pixels have graspness > 0; {fix}")
    w = f"{path} ({fix})"
    with reading(path, fix):
        return GraspnessLabel(
            g.astype(np.float32),
            o,
            scalar(f, "num_grasps", int, w),
            scalar(f, "surface_seed", int, w),
            scalar(f, "surface_points", int, w),
            scalar(f, "decay_per_m", float, w),
            scalar(f, "transfer_radius_m", float, w),
            scalar(f, "grasps_sha256", str, w),
            scalar(f, "view_sha256", str, w),
            scalar(f, "scene_sha256", str, w),
            scalar(f, "scene", str, w),
            scalar(f, "view", str, w),
        )
