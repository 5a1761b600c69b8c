"""IBS label rate: labels per second for the 40^3 grid, on a dense scene with grasps near its objects.

Grasps are the bundled LEAP box grasp moved onto each object of a generated dense primitives scene
(collisions do not matter for labelling), so the scene term sees ~10 objects as in real data.
"""

import time

import numpy as np
import torch

from cadgrasp.bench.device import device_info
from cadgrasp.data.generate import scene_name, scene_seed
from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.ibs.grid import IBSGrid
from cadgrasp.ibs.labels import IBSLabelConfig, IBSLabeler
from cadgrasp.objects import get_object_set
from cadgrasp.scenes.generate import generate_scene
from cadgrasp.structures import GraspSet


def bench_ibs(n: int = 20, device: str = "cpu", resolution: int = 40, backend: str = "auto") -> dict:
    name = scene_name("dense", 0)  # the first scene `scenes generate --density dense --seed 0` makes
    scene = generate_scene(get_object_set("primitives"), "dense", scene_seed(0, name), name=name)
    g = load_grasps(BOX_GRASPS["leap"])
    box = load_scene(BOX_SCENE).objects[0]
    T = np.repeat(g.T_table_wrist, n, 0)
    k = np.arange(n) % len(scene.objects)
    for i in range(n):
        o = scene.objects[k[i]]
        T[i, :3, 3] += o.position - box.position
    grasps = GraspSet("leap", g.joint_names, T, np.repeat(g.q, n, 0), None, [scene.objects[j].name for j in k])
    cfg = IBSLabelConfig(grid=IBSGrid(resolution, 0.2), nn_backend=backend)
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
            "resolution": resolution,
            "voxel_mm": 200 / resolution,
            "device": device,
            "nn_backend": "torch" if device.startswith("cuda") or backend == "torch" else "kdtree",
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
