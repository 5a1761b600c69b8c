"""IBS label rate: labels per second (40^3 grid by default), on a dense scene with grasps near its objects.

Grasps are the bundled LEAP box grasp moved onto each object of a generated dense primitives scene
(collisions do not matter for labelling), so the scene term sees ~10 objects as in real data.
"""

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from cadgrasp.bench.device import device_info
from cadgrasp.data.generate import scene_name, scene_seed
from cadgrasp.errors import ConfigError
from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.ibs.labels import IBSLabelConfig, IBSLabeler
from cadgrasp.objects import get_object_set
from cadgrasp.scenes.generate import DENSITIES, generate_scene
from cadgrasp.structures import GraspSet

NN_BACKENDS = ("auto", "kdtree", "torch")


@dataclass(frozen=True)
class IBSBenchConfig:
    """Settings of ``cadgrasp bench ibs``."""

    grasps: int = 20
    """Grasps labelled and timed (after one untimed warm-up label)."""
    labels: IBSLabelConfig = field(default_factory=IBSLabelConfig)
    """The IBS rule, its grid (``labels.grid.resolution`` voxels per axis) and nearest-neighbour backend, as
    ``cadgrasp ibs`` uses them."""
    device: str = "cpu"
    """Torch device of the labeller (``cpu`` or ``cuda[:N]``)."""
    objects: str = "primitives"
    """Object set of the scene (the first scene ``cadgrasp scenes generate`` makes of it)."""
    density: str = "dense"
    """Density of that scene."""

    def __post_init__(self) -> None:
        if isinstance(self.grasps, bool) or not isinstance(self.grasps, int) or self.grasps < 1:
            raise ConfigError("IBSBenchConfig", "grasps", self.grasps, "must be an integer >= 1")
        if self.labels.nn_backend not in NN_BACKENDS:
            raise ConfigError(
                "IBSBenchConfig", "labels.nn_backend", self.labels.nn_backend, f"use one of {NN_BACKENDS}"
            )
        if self.density not in DENSITIES:
            raise ConfigError("IBSBenchConfig", "density", self.density, f"use one of {list(DENSITIES)}")


def bench_ibs(config: IBSBenchConfig | None = None) -> dict:
    c = config or IBSBenchConfig()
    n, device, cfg = c.grasps, c.device, c.labels
    name = scene_name(c.density, 0)  # the first scene `scenes generate --density D --seed 0` makes
    scene = generate_scene(get_object_set(c.objects), c.density, scene_seed(0, name), name=name)
    g = load_grasps(BOX_GRASPS["leap"])
    box = load_scene(BOX_SCENE).objects[0]
    T = np.repeat(g.T_table_wrist, n, 0)
    k = np.arange(n) % len(scene.objects)
    for i in range(n):
        o = scene.objects[k[i]]
        T[i, :3, 3] += o.position - box.position
    grasps = GraspSet("leap", g.joint_names, T, np.repeat(g.q, n, 0), None, [scene.objects[j].name for j in k])
    t0 = time.perf_counter()
    lab = IBSLabeler(scene, "leap", cfg, device)
    setup = time.perf_counter() - t0
    lab.label(grasps.subset([0]))  # warm-up
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    items = lab.label(grasps)
    wall = time.perf_counter() - t0
    return {
        "benchmark": "ibs",
        "config": {
            "grasps": n,
            "resolution": cfg.grid.resolution,
            "extent_m": cfg.grid.extent_m,
            "voxel_mm": 1000 * cfg.grid.voxel_m,
            "device": device,
            "nn_backend": "torch" if device.startswith("cuda") or cfg.nn_backend == "torch" else "kdtree",
            "objects": c.objects,
            "density": c.density,
            "scene_objects": len(scene.objects),
            "hand_points": int(lab.points.surface_points.shape[0]),
            "scene_points": int(lab.scene_points.objects_fps.shape[0]) + cfg.scene_points.table_grid**2,
        },
        "device": device_info(device),
        "setup_s": setup,
        "labels_per_second": n / wall,
        "ms_per_label": 1000 * wall / n,
        "mean_occupied_voxels": float(np.mean([len(i.occupancy) for i in items])),
    }
