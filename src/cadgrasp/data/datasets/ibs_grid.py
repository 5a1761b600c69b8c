"""(c) IBS target grid + the view cloud voxelized in the IBS frame (the IBS diffusion's data, official section 4).

One item = one (scene, view) with at least ``min_visible`` IBS visible in that view (grasp point within
``visibility_radius_m`` of the view's cloud, the IBS job's rule); a sample draws ``ibs_per_item`` of them
(without replacement when there are enough, else with) and pairs each with the view's cloud moved
camera -> table (``T_table_camera``) -> IBS (``T_table_ibs``) and voxelized on the label's grid
(:func:`cadgrasp.ibs.encoding.condition_grid`: voxels holding a point strictly inside the cube).

Visibility comes from the IBS file's ``visible`` flags when it lists the view (``cadgrasp ibs label DIR --views all``),
else it is computed once at construction from the cloud the IBS job would draw
(``derive_seed(seed, scene, "cloud", k)``, ``visibility_points`` points).

No rotation augmentation: the IBS frame is canonical (origin at the grasp point, axes of the palm), so a
rotation of the camera moves the cloud and the IBS frame together and leaves both grids unchanged. What
varies per epoch is the cloud resampling (which pixels fall in the condition) and the drawn IBS.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch.utils.data import Dataset

from cadgrasp.data.datasets._common import (
    IBS_FIX,
    DatasetError,
    FileCache,
    ViewItem,
    check_common,
    sample_cloud,
    stream,
    to_tensors,
    view_items,
)
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import ConfigError
from cadgrasp.formats.ibs import load_ibs
from cadgrasp.geometry.transforms import invert_transform
from cadgrasp.ibs.encoding import grid_of, to_network_target
from cadgrasp.ibs.grid import IBSGrid
from cadgrasp.models.inputs import IBS_CONDITION_POINTS, condition_grids
from cadgrasp.seeds import derive_seed
from cadgrasp.structures import Observation, SparseIBS


@dataclass(frozen=True)
class IBSGridConfig:
    n_points: int = IBS_CONDITION_POINTS
    """Cloud points per sample voxelized into the condition (the official single-view 40,000)."""
    crop_margin_m: float = 0.2
    """Workspace crop of the cloud [m] (as ``CloudConfig``)."""
    ibs_per_item: int = 16
    """IBS per sample (official 16 per (scene, view) item)."""
    min_visible: int = 1
    """Views with fewer visible IBS are not items (official 16; 1 keeps every view that has one)."""
    visibility_radius_m: float = 0.01
    """Visible = grasp point within this distance of the view's cloud [m] (the IBS job's 1 cm)."""
    visibility_points: int = 40_000
    """Cloud size of the visibility test when the IBS file has no flags for a view (the IBS job's default)."""
    cache: bool = True
    """Keep loaded views and IBS files in memory (per DataLoader worker)."""
    seed: int = 0
    """Run seed: sample (scene s, view k) of epoch e draws from ``derive_seed(seed, s, purpose, k, e)``."""
    scenes: tuple[str, ...] | None = None
    """Scene file stems to use (None: every scene with views and IBS labels)."""

    def __post_init__(self) -> None:
        check_common("IBSGridConfig", self.n_points, self.crop_margin_m, 0.0, self.seed)
        for name in ("ibs_per_item", "min_visible", "visibility_points"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError("IBSGridConfig", name, v, "must be an integer >= 1")
        if not self.visibility_radius_m > 0:
            raise ConfigError("IBSGridConfig", "visibility_radius_m", self.visibility_radius_m, "must be > 0 [m]")
        if self.scenes is not None:
            object.__setattr__(self, "scenes", tuple(self.scenes))


class IBSGridDataset(Dataset):
    """(target, condition) grids of visible IBS per view; deterministic in (seed, index, epoch).

    Sample dict (M = ``ibs_per_item``, R = the label grid's resolution, 40 by default; grids in the IBS frame,
    voxel (i, j, k) flat index (i R + j) R + k, see :mod:`cadgrasp.ibs.grid`):

    ================== ================= ======= ==================================================
    key                shape             dtype   meaning
    ================== ================= ======= ==================================================
    ``target``         (M, 2, R, R, R)   float32 ch0 +1 IBS surface / -1; ch1 -1, +1 other-finger, +2 thumb
    ``condition``      (M, 1, R, R, R)   float32 1 where a view-cloud point falls, else 0
    ``T_camera_ibs``   (M, 4, 4)         float32 IBS frame in the camera frame (translation [m])
    ``T_table_ibs``    (M, 4, 4)         float32 IBS frame in the table frame
    ``ibs_index``      (M,)              int64   row in ``ibs/<scene>.npz``
    ``item``, ``view`` ()                int64   dataset index, view index
    ================== ================= ======= ==================================================
    """

    def __init__(self, root: str | Path, config: IBSGridConfig | None = None) -> None:
        self.cfg = config or IBSGridConfig()
        self.layout = DatasetLayout(Path(root))
        views = view_items(self.layout, self.cfg.scenes)
        scenes = sorted({v.scene for v in views if self.layout.ibs(v.scene).is_file()})
        if not scenes:
            raise DatasetError(
                f"no scene of {self.layout.root} with views has IBS labels (expected "
                f"{self.layout.ibs(views[0].scene)}); {IBS_FIX}"
            )
        self.cache = FileCache(self.cfg.cache)
        self.items: list[ViewItem] = []
        self.visible: list[np.ndarray] = []
        """Per item, the indices of its visible IBS."""
        grids = set()
        for v in views:
            if v.scene not in scenes:
                continue
            ibs = self.scene_ibs(v.scene)
            grids.add((ibs[0].resolution, ibs[0].extent_m) if ibs else None)
            idx = self._visible(v, ibs)
            if len(idx) >= self.cfg.min_visible:
                self.items.append(v)
                self.visible.append(idx)
        grids.discard(None)
        if len(grids) > 1:
            raise DatasetError(
                f"the IBS files of {self.layout.root} use different grids {sorted(grids)}; "
                "recompute them with one config (`cadgrasp ibs label DIR --overwrite`)"
            )
        if not self.items:
            raise DatasetError(
                f"no view of {self.layout.root} has {self.cfg.min_visible} visible IBS; lower min_visible or "
                "render more views (`cadgrasp scenes render DIR`)"
            )
        self.grid = IBSGrid(*grids.pop())
        self.epoch = 0

    def scene_ibs(self, scene: str) -> list[SparseIBS]:
        return self.cache.get("ibs", self.layout.ibs(scene), load_ibs)[0]

    def _visible(self, v: ViewItem, ibs: list[SparseIBS]) -> np.ndarray:
        if not ibs:
            return np.zeros(0, np.int64)
        _, vis, names = self.cache.get("ibs", self.layout.ibs(v.scene), load_ibs)
        name = self.layout.view_name(v.view)
        if vis is not None and name in names and self.cfg.visibility_radius_m == 0.01:
            return np.flatnonzero(vis[names.index(name)])
        cropped = self.cache.cropped(self.layout.view(v.scene, v.view), self.cfg.crop_margin_m)
        seed = derive_seed(self.cfg.seed, v.scene, "cloud", v.view)
        cloud = sample_cloud(cropped, self.cfg.visibility_points, seed).points_table
        p = np.stack([it.T_table_ibs[:3, 3] for it in ibs])
        d, _ = cKDTree(cloud).query(p)
        return np.flatnonzero(d < self.cfg.visibility_radius_m)

    def cloud(self, index: int, epoch: int = 0) -> Observation:
        """The view cloud sample ``index`` of ``epoch`` voxelizes into its conditions (table frame, ``n_points``)."""
        item = self.items[index]
        cropped = self.cache.cropped(self.layout.view(item.scene, item.view), self.cfg.crop_margin_m)
        cloud_seed = int(stream(self.cfg.seed, item, "ibs_cloud", epoch).integers(2**62))
        return sample_cloud(cropped, self.cfg.n_points, cloud_seed)

    def __len__(self) -> int:
        return len(self.items)

    def set_epoch(self, epoch: int) -> None:
        """Later samples use ``epoch`` (call before each epoch; DataLoader workers must not be persistent)."""
        self.epoch = int(epoch)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return self.sample(index, self.epoch)

    def sample(self, index: int, epoch: int = 0) -> dict[str, torch.Tensor]:
        item, cand = self.items[index], self.visible[index]
        M = self.cfg.ibs_per_item
        rng = stream(self.cfg.seed, item, "ibs", epoch)
        pick = cand[rng.choice(len(cand), size=M, replace=len(cand) < M)]
        cloud = self.cloud(index, epoch)
        ibs = self.scene_ibs(item.scene)
        T_camera_table = invert_transform(cloud.T_table_camera)
        target = [to_network_target(ibs[i]) for i in pick]
        T_ti = np.stack([ibs[i].T_table_ibs for i in pick])
        out = {
            "target": np.stack(target),
            "condition": condition_grids(cloud.points_table, T_ti, grid_of(ibs[pick[0]])),
            "T_camera_ibs": (T_camera_table @ T_ti).astype(np.float32),
            "T_table_ibs": T_ti.astype(np.float32),
            "ibs_index": pick.astype(np.int64),
            "item": np.array(index, dtype=np.int64),
            "view": np.array(item.view, dtype=np.int64),
        }
        return to_tensors(out)
