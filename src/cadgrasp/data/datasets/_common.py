"""Shared parts of the training datasets: dataset checks, the in-memory file cache, seeded streams, augmentation.

Frames: ``table`` (z up, table top at z = 0), ``camera`` (OpenCV: x right, y down, z forward, of the view's
``T_table_camera``) and ``camera'`` (the *augmented* camera frame: the camera frame turned by ``R_aug`` about
its optical axis z). Every sample states its frame; with augmentation off ``camera'`` is ``camera``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import CadGraspError, ConfigError
from cadgrasp.formats.graspness import GraspnessLabel, load_graspness
from cadgrasp.formats.views import load_view
from cadgrasp.rendering.pointcloud import workspace_points
from cadgrasp.seeds import derive_seed
from cadgrasp.structures import DepthView, Observation

PREPARE = "`cadgrasp data prepare DIR` (views, graspness and IBS labels, resumable, with the folder's settings)"
RENDER_FIX = f"make them with {PREPARE}"
GRASPNESS_FIX = f"make them with {PREPARE}"
GRASPS_FIX = "make them with `cadgrasp synth DIR`, then run `cadgrasp data prepare DIR`"
IBS_FIX = f"make them with {PREPARE}"


class DatasetError(CadGraspError):
    """A dataset folder lacks what a training dataset reads (views, labels, grasps); the message names the command."""


@dataclass(frozen=True)
class ViewItem:
    """One view of one scene: the unit every dataset indexes."""

    scene: str
    """Scene file stem."""
    view: int
    """View index (``views/<scene>/view_XXXX.npz``)."""


def view_items(layout: DatasetLayout, scenes: tuple[str, ...] | None) -> list[ViewItem]:
    """Every (scene, view) of the folder (or of ``scenes``), sorted by scene then view; errors name the fix."""
    names = layout.scene_names()
    if scenes is not None:
        missing = [s for s in scenes if s not in names]
        if missing:
            raise DatasetError(
                f"{layout.root} has no scene file for {', '.join(missing)}; scenes there: {', '.join(names[:8])}"
                + (" ..." if len(names) > 8 else "")
            )
        names = [s for s in names if s in set(scenes)]
    items = [ViewItem(s, layout.view_index(p)) for s in names for p in layout.list_views(s)]
    if not items:
        raise DatasetError(
            f"no scene of {layout.root} has views (expected {layout.view(names[0], 0)} and so on); {RENDER_FIX}"
        )
    return items


def require_files(paths: list[Path], what: str, fix: str) -> None:
    """A clear error when some of ``paths`` are missing, naming how many, the first one and the fix."""
    missing = [p for p in paths if not p.is_file()]
    if missing:
        raise DatasetError(f"{len(missing)} of {len(paths)} {what} are missing (first: {missing[0]}); {fix}")


class FileCache:
    """Loads views and graspness labels, keeping them in memory when ``enabled`` (one cache per worker process)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._store: dict[tuple[str, Path], object] = {}

    def get(self, kind: str, path: Path, load):
        key = (kind, path)
        if key in self._store:
            return self._store[key]
        obj = load(path)
        if self.enabled:
            self._store[key] = obj
        return obj

    def view(self, path: Path) -> DepthView:
        return self.get("view", path, load_view)

    def cropped(self, path: Path, crop_margin_m: float) -> CroppedView:
        """The view's cropped cloud; cached (when enabled) in place of the view, which is then not needed."""
        return self.get(f"cropped@{crop_margin_m!r}", path, lambda p: crop_view(self.view_uncached(p), crop_margin_m))

    def view_uncached(self, path: Path) -> DepthView:
        return self._store.get(("view", path)) or load_view(path)

    def graspness(self, path: Path) -> GraspnessLabel:
        return self.get("graspness", path, load_graspness)


def stream(seed: int, item: ViewItem, purpose: str, epoch: int) -> np.random.Generator:
    """The generator of one random stream of one sample: ``(seed, scene, purpose, view, epoch)``."""
    return np.random.default_rng(derive_seed(seed, item.scene, purpose, item.view, epoch))


@dataclass
class CroppedView:
    """A view's back-projected pixels after the workspace crop: the deterministic part of every cloud of it."""

    points_table: np.ndarray
    """(M, 3) float32 [m], table frame."""
    pixel_index: np.ndarray
    """(M,) int64 flat pixel index."""
    segment: np.ndarray
    """(M,) int16 segmentation (0 table, k + 1 object k)."""
    T_table_camera: np.ndarray
    source: str


def crop_view(view: DepthView, crop_margin_m: float) -> CroppedView:
    """The view's workspace points (:func:`cadgrasp.rendering.pointcloud.workspace_points`, as
    :func:`cadgrasp.rendering.view_to_observation` crops them), kept for resampling."""
    if view.segmentation is None:
        raise DatasetError(
            f"view {view.view_index} of {view.scene} has no segmentation (a real camera?); training views must be "
            f"rendered: {RENDER_FIX}"
        )
    pt, idx, seg = workspace_points(view, crop_margin_m)
    if len(pt) == 0:
        raise DatasetError(f"view {view.view_index} of {view.scene}: the depth image has no valid pixel; {RENDER_FIX}")
    # float32 halves the cache; the samples are float32 anyway (same values as view_to_observation's)
    return CroppedView(
        pt.astype(np.float32), idx, seg, view.T_table_camera.copy(), f"{view.scene}#view{view.view_index}"
    )


def sample_cloud(cropped: CroppedView, n_points: int, seed: int) -> Observation:
    """``n_points`` of the cropped pixels drawn with replacement (as the official loader and ``view_to_observation``
    with the same seed)."""
    pick = np.random.default_rng(seed).choice(len(cropped.points_table), size=n_points, replace=True)
    return Observation(
        points_table=cropped.points_table[pick].astype(np.float32),
        T_table_camera=cropped.T_table_camera,
        labels=cropped.segment[pick],
        source=cropped.source,
        pixel_index=cropped.pixel_index[pick].astype(np.int64),
    )


def rotation_about_z(theta: float) -> np.ndarray:
    """(3, 3) rotation by ``theta`` [rad] about z."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def augmentation(rng: np.random.Generator, enabled: bool, max_angle_rad: float) -> np.ndarray:
    """``R_aug`` (3, 3): camera' <- camera, an angle uniform in [-max, max] about the optical axis (identity when off).

    The angle is drawn even when augmentation is off, so switching it does not shift the later draws.
    """
    theta = rng.uniform(-max_angle_rad, max_angle_rad)
    return rotation_about_z(theta) if enabled else np.eye(3)


def check_common(owner: str, n_points: int, crop_margin_m: float, max_angle_rad: float, seed: int) -> None:
    if isinstance(n_points, bool) or not isinstance(n_points, int) or n_points < 1:
        raise ConfigError(owner, "n_points", n_points, "must be an integer >= 1 (points per sample)")
    if not crop_margin_m >= 0:
        raise ConfigError(owner, "crop_margin_m", crop_margin_m, "must be >= 0 [m]")
    if not 0 <= max_angle_rad <= np.pi:
        raise ConfigError(owner, "max_angle_rad", max_angle_rad, "must be in [0, pi] [rad]")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ConfigError(owner, "seed", seed, "must be an integer")


def to_tensors(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """Arrays as tensors of the same shapes (``np.ascontiguousarray`` alone would turn a 0-d index into (1,))."""
    return {k: torch.from_numpy(np.ascontiguousarray(v)).reshape(np.shape(v)) for k, v in arrays.items()}


def homogeneous(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    return T
