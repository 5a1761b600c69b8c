"""Job ``render``: depth views of every scene, ``<root>/views/<scene>/view_XXXX.npz`` (resumable).

View ``k`` of scene ``s`` has the camera pose drawn from ``derive_seed(seed, s, "view", k)`` and, with
``noise``, depth noise from ``derive_seed(seed, s, "noise", k)`` (:mod:`cadgrasp.seeds`): a view depends
only on (seed, scene, view index), never on how many views were asked for.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cadgrasp.data.executor import Executor
from cadgrasp.data.jobs import JobRunner, Progress
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import ConfigError
from cadgrasp.formats import load_scene
from cadgrasp.formats.views import save_view
from cadgrasp.rendering import CameraIntrinsics, SceneRenderer, add_depth_noise, sample_views
from cadgrasp.seeds import derive_seed

JOB_VERSION = 2
"""2: one seed per view from :func:`cadgrasp.seeds.derive_seed` (1 drew all poses from one stream per scene)."""


@dataclass(frozen=True)
class RenderConfig:
    views: int = 16
    """Views per scene (indices 0..views-1)."""
    size: tuple[int, int] = (640, 480)
    """Image width and height [px]; the intrinsics are the default camera's, resized."""
    backend: str = "auto"
    """``gl`` (EGL/OSMesa), ``raycast`` (CPU) or ``auto`` (gl when available)."""
    noise: bool = False
    """Add the depth-noise model (:func:`cadgrasp.rendering.add_depth_noise`)."""
    seed: int = 0
    """Run seed of the camera poses and the noise."""

    def __post_init__(self) -> None:
        if isinstance(self.views, bool) or not isinstance(self.views, int) or self.views < 1:
            raise ConfigError("RenderConfig", "views", self.views, "must be an integer >= 1")
        if len(self.size) != 2 or min(self.size) < 8:
            raise ConfigError("RenderConfig", "size", self.size, "must be (width, height), each >= 8 px")
        if self.backend not in ("auto", "gl", "raycast"):
            raise ConfigError("RenderConfig", "backend", self.backend, "use auto, gl or raycast")


def view_pose(scene: str, index: int, seed: int = 0) -> np.ndarray:
    """Camera pose ``T_table_camera`` (4, 4) of view ``index`` of ``scene`` (a scene file stem)."""
    return sample_views(1, derive_seed(seed, scene, "view", index))[0]


@dataclass(frozen=True)
class RenderWork:
    """The views of one scene: ``work(name) -> (view files, stats)`` (picklable, for any executor)."""

    root: Path
    config: RenderConfig

    def __call__(self, name: str) -> tuple[list[Path], dict]:
        cfg, layout = self.config, DatasetLayout(self.root)
        scene = load_scene(layout.scene(name))
        r = SceneRenderer(scene, CameraIntrinsics().resized(*cfg.size), backend=cfg.backend)
        out = []
        try:
            for k in range(cfg.views):
                v = r.render(view_pose(name, k, cfg.seed), view_index=k)
                v.scene = layout.scene(name).name
                if cfg.noise:
                    v = add_depth_noise(v, seed=derive_seed(cfg.seed, name, "noise", k))
                p = layout.view(name, k)
                save_view(v, p)
                out.append(p)
        finally:
            r.close()
        return out, {"views": cfg.views, "backend": r.backend}


def scene_files(folder: Path) -> list[Path]:
    """Compatibility wrapper: :meth:`DatasetLayout.scene_files`."""
    return DatasetLayout(Path(folder)).scene_files()


def render_scenes(
    folder: str | Path,
    config: RenderConfig | None = None,
    progress: Progress | None = None,
    overwrite: bool = False,
    executor: Executor | None = None,
) -> dict:
    """Render every scene of the dataset ``folder``; returns the job summary. ``executor``
    (:mod:`cadgrasp.data.executor`) renders the scenes elsewhere (Ray) with the same files."""
    cfg = config or RenderConfig()
    layout = DatasetLayout(Path(folder))
    names = layout.scene_names()
    runner = JobRunner(
        layout,
        "render",
        JOB_VERSION,
        cfg,
        names,
        inputs=lambda s: [layout.scene(s)],
        overwrite=overwrite,
        progress=progress,
    )

    runner.run(RenderWork(layout.root, cfg), executor)
    stats = runner.stats()
    s = runner.finish({"scenes": len(names), "views": sum(v["views"] for v in stats.values())})
    backends = sorted({v["backend"] for v in stats.values()})
    return {
        **s,
        "views_written": s["scenes_done"] * cfg.views,
        "views_skipped": s["scenes_skipped"] * cfg.views,
        "backend": backends[0] if len(backends) == 1 else backends,
        "size": list(cfg.size),
        "out": str(layout.views_dir),
    }
