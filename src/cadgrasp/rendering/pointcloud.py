"""Depth image -> point cloud, the original's workspace crop, and fixed-size resampling."""

from dataclasses import dataclass

import numpy as np

from cadgrasp.errors import CadGraspError, ConfigError
from cadgrasp.structures import DepthView, Observation


@dataclass(frozen=True)
class CloudConfig:
    n_points: int = 40_000
    """Points per observation, drawn with replacement (as the original)."""
    crop_margin_m: float = 0.2
    """The workspace box is the table-frame bounding box of the foreground points grown by this [m]."""

    def __post_init__(self) -> None:
        if self.n_points < 1:
            raise ConfigError("CloudConfig", "n_points", self.n_points, "must be an integer >= 1")
        if not self.crop_margin_m >= 0:
            raise ConfigError("CloudConfig", "crop_margin_m", self.crop_margin_m, "must be >= 0 [m]")


def backproject(view: DepthView) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points (M, 3) of every pixel with depth > 0, and their flat pixel indices (M,)."""
    z = view.depth.reshape(-1).astype(np.float64)
    idx = np.flatnonzero(z > 0)
    H, W = view.depth.shape
    v, u = np.divmod(idx, W)
    K = view.K
    x = (u - K[0, 2]) / K[0, 0] * z[idx]
    y = (v - K[1, 2]) / K[1, 1] * z[idx]
    return np.stack([x, y, z[idx]], 1), idx


def to_table(points_camera: np.ndarray, T_table_camera: np.ndarray) -> np.ndarray:
    return points_camera @ T_table_camera[:3, :3].T + T_table_camera[:3, 3]


def workspace_points(view: DepthView, crop_margin_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Table-frame points (M, 3) [m] of the view's valid pixels inside the original's workspace crop, their
    flat pixel indices (M,) and segment labels (M,) int16 (None without segmentation); M = 0 when the depth
    image has no valid pixel.

    The workspace is the table-frame bounding box of the foreground grown by ``crop_margin_m``; without
    segmentation (real cameras) every point above the table plane (z > 5 mm) counts as foreground.
    """
    pc, idx = backproject(view)
    pt = to_table(pc, view.T_table_camera)
    labels = None if view.segmentation is None else view.segmentation.reshape(-1)[idx].astype(np.int16)
    fg = labels > 0 if labels is not None else pt[:, 2] > 0.005
    if fg.any():
        lo = pt[fg].min(0) - crop_margin_m
        hi = pt[fg].max(0) + crop_margin_m
        keep = np.all((pt >= lo) & (pt <= hi), axis=1)
        pt, idx, labels = pt[keep], idx[keep], None if labels is None else labels[keep]
    return pt, idx, labels


def view_to_observation(view: DepthView, config: CloudConfig | None = None, seed: int = 0) -> Observation:
    """Back-project, crop to the workspace around the foreground (:func:`workspace_points`), and resample to
    ``n_points``."""
    cfg = config or CloudConfig()
    pt, idx, labels = workspace_points(view, cfg.crop_margin_m)
    if len(pt) == 0:
        raise CadGraspError(f"view {view.view_index} of {view.scene}: the depth image has no valid pixel")
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(pt), size=cfg.n_points, replace=True)
    return Observation(
        points_table=pt[pick].astype(np.float32),
        T_table_camera=view.T_table_camera.copy(),
        labels=None if labels is None else labels[pick],
        source=f"{view.scene}#view{view.view_index}",
        pixel_index=idx[pick].astype(np.int64),
        image_hw=(view.height, view.width),
    )
