"""(a) View cloud -> objectness and graspness per point (the scene network's first heads, official section 3).

One sample = one rendered view: ``n_points`` pixels with depth, after the workspace crop, drawn with
replacement (as the official loader), in the (augmented) camera frame, with the per-pixel labels of
``graspness/<scene>/view_XXXX.npz`` gathered by pixel index (:func:`cadgrasp.data.graspness.labels_for_observation`).
The label files store g >= 0; the target here is ``log(g + graspness_eps)`` (the official 1e-3), applied in
:meth:`ViewCloudDataset.sample`, nowhere else.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from cadgrasp.data.datasets._common import (
    GRASPNESS_FIX,
    FileCache,
    ViewItem,
    augmentation,
    check_common,
    homogeneous,
    require_files,
    sample_cloud,
    stream,
    to_tensors,
    view_items,
)
from cadgrasp.data.graspness import labels_for_observation
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import ConfigError
from cadgrasp.geometry.transforms import invert_transform
from cadgrasp.models.inputs import SCENE_NET_POINTS, scene_net_inputs

__all__ = ["ViewCloudConfig", "ViewCloudDataset", "scene_net_inputs"]


@dataclass(frozen=True)
class ViewCloudConfig:
    n_points: int = SCENE_NET_POINTS
    """Points per sample, drawn with replacement from the cropped view (DexGraspNet 2.0 uses 40,000)."""
    crop_margin_m: float = 0.2
    """Workspace crop: the foreground's table-frame bounding box grown by this [m] (as ``CloudConfig``)."""
    augment: bool = True
    """Random rotation about the camera's optical axis (DexGraspNet 2.0's augmentation)."""
    max_angle_rad: float = float(np.pi)
    """The rotation angle is uniform in [-max, max] [rad]; pi = the full circle."""
    graspness_eps: float = 1e-3
    """Graspness target = log(g + eps) (the official 1e-3, so g = 0 maps to log(1e-3) = -6.91)."""
    labels: bool = True
    """Read the graspness labels; False gives points, segment and objectness (from the segmentation) only."""
    cache: bool = True
    """Keep loaded views and labels in memory (per DataLoader worker)."""
    seed: int = 0
    """Run seed: sample (scene s, view k) of epoch e draws from ``derive_seed(seed, s, purpose, k, e)``."""
    scenes: tuple[str, ...] | None = None
    """Scene file stems to use (None: every scene with views)."""

    def __post_init__(self) -> None:
        check_common("ViewCloudConfig", self.n_points, self.crop_margin_m, self.max_angle_rad, self.seed)
        if not self.graspness_eps > 0:
            raise ConfigError("ViewCloudConfig", "graspness_eps", self.graspness_eps, "must be > 0 (log(g + eps))")
        if self.scenes is not None:
            object.__setattr__(self, "scenes", tuple(self.scenes))


class ViewCloudDataset(Dataset):
    """Per-view clouds with objectness and graspness; deterministic in (seed, index, epoch).

    Sample dict (N = ``n_points``; ``camera'`` = camera frame turned by ``R_aug`` about z):

    ====================== ============== ======= ====================================================
    key                    shape          dtype   meaning
    ====================== ============== ======= ====================================================
    ``points``             (N, 3)         float32 cloud [m], camera' frame
    ``objectness``         (N,)           int64   1 on an object, 0 on the table (segmentation > 0)
    ``graspness``          (N,)           float32 log(g + eps) (only with ``labels``)
    ``segment``            (N,)           int64   0 table, k + 1 scene object k
    ``pixel_index``        (N,)           int64   flat pixel index v W + u in the view
    ``image_hw``           (2,)           int64   the view's image height H and width W [px]
    ``height``             (N,)           float32 height above the table [m] (table-frame z)
    ``T_camera_table``     (4, 4)         float32 table -> camera' (includes R_aug)
    ``R_aug``              (3, 3)         float32 camera' <- camera (identity without augmentation)
    ``item``               ()             int64   dataset index; ``view``: view index
    ====================== ============== ======= ====================================================
    """

    def __init__(self, root: str | Path, config: ViewCloudConfig | None = None) -> None:
        self.cfg = config or ViewCloudConfig()
        self.layout = DatasetLayout(Path(root))
        self.items: list[ViewItem] = view_items(self.layout, self.cfg.scenes)
        if self.cfg.labels:
            require_files(
                [self.layout.graspness(i.scene, i.view) for i in self.items], "graspness labels", GRASPNESS_FIX
            )
        self.cache = FileCache(self.cfg.cache)
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.items)

    def set_epoch(self, epoch: int) -> None:
        """Later samples use ``epoch`` (call before each epoch; DataLoader workers must not be persistent)."""
        self.epoch = int(epoch)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return self.sample(index, self.epoch)

    def sample(self, index: int, epoch: int = 0) -> dict[str, torch.Tensor]:
        arrays, _ = self.sample_arrays(index, epoch)
        return to_tensors(arrays)

    def sample_arrays(self, index: int, epoch: int) -> tuple[dict[str, np.ndarray], dict]:
        """The sample as numpy arrays, and the unaugmented camera-frame context the grasp dataset builds on."""
        item = self.items[index]
        path = self.layout.view(item.scene, item.view)
        cropped = self.cache.cropped(path, self.cfg.crop_margin_m)
        obs = sample_cloud(cropped, self.cfg.n_points, int(stream(self.cfg.seed, item, "cloud", epoch).integers(2**62)))
        R_aug = augmentation(stream(self.cfg.seed, item, "augment", epoch), self.cfg.augment, self.cfg.max_angle_rad)
        points_camera = obs.points_camera.astype(np.float64)  # (N, 3) unaugmented camera frame
        T_camera_table = invert_transform(cropped.T_table_camera)
        segment = np.asarray(obs.labels, dtype=np.int64)
        out = {
            **scene_net_inputs(obs, self.cache.get("image_hw", path, _image_hw), R_aug),
            "objectness": (segment > 0).astype(np.int64),
            "segment": segment,
            "T_camera_table": (homogeneous(R_aug) @ T_camera_table).astype(np.float32),
            "R_aug": R_aug.astype(np.float32),
            "item": np.array(index, dtype=np.int64),
            "view": np.array(item.view, dtype=np.int64),
        }
        if self.cfg.labels:
            label = self.cache.graspness(self.layout.graspness(item.scene, item.view))
            g, o = labels_for_observation(obs, label)  # also checks the label is this view's
            out["graspness"] = np.log(g.astype(np.float64) + self.cfg.graspness_eps).astype(np.float32)
            out["objectness"] = o.astype(np.int64)
        ctx = {
            "item": item,
            "points_camera": points_camera,
            "R_aug": R_aug,
            "T_camera_table": T_camera_table,
        }
        return out, ctx


def _image_hw(path: Path) -> tuple[int, int]:
    """(H, W) of a view file's depth image (the crop cache keeps no image; reading one array is cheap)."""
    with np.load(path) as f:
        return tuple(int(n) for n in f["depth"].shape)
