"""Scene generation (drop + settle) in scenes per minute, and views (render + point cloud) per second."""

import time

from cadgrasp.bench.device import device_info
from cadgrasp.data.generate import scene_name, scene_seed
from cadgrasp.data.render import view_pose
from cadgrasp.objects import get_object_set
from cadgrasp.rendering import CameraIntrinsics, CloudConfig, SceneRenderer, view_to_observation
from cadgrasp.scenes.generate import generate_scene


def bench_scenes(
    objects: str = "random_urdfs",
    density: str = "dense",
    count: int = 10,
    views: int = 20,
    size: tuple[int, int] = (640, 480),
    backend: str = "auto",
    n_points: int = 40_000,
) -> dict:
    s = get_object_set(objects)
    t0 = time.perf_counter()
    names = [scene_name(density, k) for k in range(count)]  # the scenes `scenes generate --seed 0` makes
    scenes = [generate_scene(s, density, scene_seed(0, n), name=n) for n in names]
    gen_s = time.perf_counter() - t0
    intr = CameraIntrinsics().resized(*size)
    render_s = cloud_s = 0.0
    n_views = 0
    used = None
    for k, sc in enumerate(scenes[: max(1, min(count, 3))]):
        r = SceneRenderer(sc, intr, backend=backend)
        used = r.backend
        r.render(view_pose(names[k], views, 0))  # warm-up (GL context, ray buffers), a view not timed
        for i in range(views):
            T = view_pose(names[k], i, 0)
            t = time.perf_counter()
            v = r.render(T)
            render_s += time.perf_counter() - t
            t = time.perf_counter()
            view_to_observation(v, CloudConfig(n_points=n_points))
            cloud_s += time.perf_counter() - t
            n_views += 1
        r.close()
    return {
        "benchmark": "scenes",
        "config": {
            "objects": objects,
            "density": density,
            "scenes": count,
            "views": n_views,
            "size": list(size),
            "backend": used,
            "n_points": n_points,
        },
        "device": device_info(),
        "scenes_per_minute": 60 * count / gen_s,
        "mean_objects": sum(len(sc.objects) for sc in scenes) / count,
        "views_per_second": n_views / (render_s + cloud_s),
        "render_ms": 1000 * render_s / n_views,
        "cloud_ms": 1000 * cloud_s / n_views,
    }
