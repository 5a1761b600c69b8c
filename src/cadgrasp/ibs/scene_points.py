"""Point sets of a scene's complete geometry (known in simulation), for IBS labels.

As the official code: the scene set S is 4,096 farthest-point samples of area-uniform samples of the
union of object surfaces (5 x 4,096 here; the official code draws 20 x 4,096, which only makes FPS
slower: the 4,096 FPS points cover the surfaces alike), plus a 60 x 60 table grid at 1 cm, z = 0 (centred below the
grasp point here, so scenes need not be centred on the origin); the target set O is 8,192 // n_objects
area-uniform samples of the target object.
"""

from dataclasses import dataclass

import numpy as np
import torch

from cadgrasp.geometry.sampling import farthest_point_sampling
from cadgrasp.scenes.mjcf_scene import object_bodies
from cadgrasp.scenes.surface import sample_geoms, static_scene_model
from cadgrasp.structures import Scene


@dataclass(frozen=True)
class ScenePointConfig:
    scene_points: int = 4096
    oversample: int = 5
    object_points_total: int = 8192
    table_grid: int = 60
    table_spacing_m: float = 0.01
    seed: int = 0


class ScenePoints:
    """Surface samples of every object of a scene (table frame), computed once per scene."""

    def __init__(self, scene: Scene, config: ScenePointConfig | None = None) -> None:
        self.scene = scene
        self.cfg = cfg = config or ScenePointConfig()
        m, d = static_scene_model(scene)
        rng = np.random.default_rng(cfg.seed)
        self.object_geoms = [np.flatnonzero(m.geom_bodyid == b) for b in object_bodies(m, scene)]
        self._m, self._d, self._rng = m, d, rng
        n_obj = max(1, len(scene.objects))
        all_pts = self.sample_objects(list(range(len(scene.objects))), cfg.scene_points * cfg.oversample)
        if len(all_pts):
            pick = farthest_point_sampling(torch.as_tensor(all_pts), cfg.scene_points, cfg.seed).numpy()
            self.objects_fps = all_pts[pick]
        else:
            self.objects_fps = np.zeros((0, 3))
        self.per_object = (
            [self.sample_objects([i], cfg.object_points_total // n_obj) for i in range(n_obj)] if scene.objects else []
        )

    def sample_objects(self, which: list[int], n: int) -> np.ndarray:
        """n area-uniform surface points [m] (table frame) on the union of the given objects."""
        geoms = np.concatenate([self.object_geoms[i] for i in which]) if which else np.zeros(0, int)
        return sample_geoms(self._m, self._d, geoms, n, self._rng)[0]

    def table_grid(self, centre_xy: np.ndarray) -> np.ndarray:
        c = self.cfg
        ticks = (np.arange(c.table_grid) - c.table_grid / 2) * c.table_spacing_m
        gx, gy = np.meshgrid(ticks + centre_xy[0], ticks + centre_xy[1], indexing="ij")
        return np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)

    def scene_set(self, centre_xy: np.ndarray) -> np.ndarray:
        """S: object FPS samples plus the table grid around ``centre_xy``."""
        return np.concatenate([self.objects_fps, self.table_grid(centre_xy)])

    def nearest_object(self, p: np.ndarray) -> int:
        d = [np.linalg.norm(o - p, axis=1).min() if len(o) else np.inf for o in self.per_object]
        return int(np.argmin(d))
