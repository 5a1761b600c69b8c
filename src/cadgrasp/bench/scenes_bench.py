"""Scene generation (drop + settle) in scenes per minute, and views (render + point cloud) per second."""

import time
from dataclasses import dataclass, field

from cadgrasp.bench.device import device_info
from cadgrasp.data.generate import GenerateConfig, scene_name, scene_seed
from cadgrasp.data.render import RenderConfig, view_pose
from cadgrasp.errors import ConfigError
from cadgrasp.objects import get_object_set
from cadgrasp.rendering import CameraIntrinsics, CloudConfig, SceneRenderer, view_to_observation
from cadgrasp.scenes.generate import generate_scene


@dataclass(frozen=True)
class ScenesBenchConfig:
    """Settings of ``cadgrasp bench scenes``: the scenes ``cadgrasp scenes generate`` would make (scenes
    0..count-1 of ``generate``), rendered as ``cadgrasp scenes render`` would (``render``)."""

    count: int = 10
    """Fresh scenes generated and timed."""
    rendered_scenes: int = 3
    """Of these, the first this many are rendered (``render.views`` views each)."""
    generate: GenerateConfig = field(default_factory=lambda: GenerateConfig(objects="random_urdfs"))
    """Object set, density and run seed of the scenes."""
    render: RenderConfig = field(default_factory=lambda: RenderConfig(views=20))
    """Views per scene, image size and renderer backend."""
    cloud: CloudConfig = field(default_factory=CloudConfig)
    """Back-projection of each view to its point cloud."""

    def __post_init__(self) -> None:
        for name in ("count", "rendered_scenes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError("ScenesBenchConfig", name, v, "must be an integer >= 1")


def bench_scenes(config: ScenesBenchConfig | None = None) -> dict:
    c = config or ScenesBenchConfig()
    gen, rcfg = c.generate, c.render
    s = get_object_set(gen.objects)
    split = s.resolve_split(gen.split)  # None: the set's default, as `scenes generate` resolves it
    t0 = time.perf_counter()
    names = [scene_name(gen.density, k) for k in range(c.count)]  # the scenes `scenes generate` makes
    scenes = [generate_scene(s, gen.density, scene_seed(gen.seed, n), split, name=n, config=gen.scene) for n in names]
    gen_s = time.perf_counter() - t0
    intr = CameraIntrinsics().resized(*rcfg.size)
    render_s = cloud_s = 0.0
    n_views = 0
    used = None
    for k, sc in enumerate(scenes[: min(c.count, c.rendered_scenes)]):
        r = SceneRenderer(sc, intr, backend=rcfg.backend)
        used = r.backend
        r.render(view_pose(names[k], rcfg.views, rcfg.seed))  # warm-up (GL context, ray buffers), not timed
        for i in range(rcfg.views):
            T = view_pose(names[k], i, rcfg.seed)
            t = time.perf_counter()
            v = r.render(T)
            render_s += time.perf_counter() - t
            t = time.perf_counter()
            view_to_observation(v, c.cloud)
            cloud_s += time.perf_counter() - t
            n_views += 1
        r.close()
    return {
        "benchmark": "scenes",
        "config": {
            "objects": gen.objects,
            "density": gen.density,
            "seed": gen.seed,
            "scenes": c.count,
            "rendered_scenes": min(c.count, c.rendered_scenes),
            "views": n_views,
            "size": list(rcfg.size),
            "backend": used,
            "n_points": c.cloud.n_points,
        },
        "device": device_info(),
        "scenes_per_minute": 60 * c.count / gen_s,
        "mean_objects": sum(len(sc.objects) for sc in scenes) / c.count,
        "views_per_second": n_views / (render_s + cloud_s),
        "render_ms": 1000 * render_s / n_views,
        "cloud_ms": 1000 * cloud_s / n_views,
    }
