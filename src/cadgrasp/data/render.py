"""Job ``render``: depth views of every scene, ``<root>/views/<scene>/view_XXXX.npz`` (resumable).

View ``k`` of scene ``s`` has the camera pose drawn from ``derive_seed(seed, s, "view", k)`` and, with
``noise``, depth noise from ``derive_seed(seed, s, "noise", k)`` (:mod:`cadgrasp.seeds`): a view depends
only on (seed, scene, view index), never on how many views were asked for.

``randomize`` (domain randomization, for training views that look like a real camera's): camera poses from
:data:`cadgrasp.rendering.camera.RANDOMIZED_VIEWS` (any roll, elevations 20-90 deg), structures that are not objects
beside the table (:mod:`cadgrasp.rendering.fixtures`, from ``derive_seed(seed, s, "fixtures", k)``), the depth of an
active-stereo camera (:func:`cadgrasp.rendering.noise.add_stereo_noise`) and, in ``mask_cut`` of the views, the
straight cut edge of a workspace mask (pixels beyond a line on the table, ``derive_seed(seed, s, "mask", k)``).
"""

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from cadgrasp.configs import LEGACY, check_fields
from cadgrasp.data.executor import Executor
from cadgrasp.data.jobs import JobRunner, Progress
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import ConfigError
from cadgrasp.formats import load_scene
from cadgrasp.formats.views import save_view
from cadgrasp.rendering import CameraIntrinsics, SceneRenderer, ViewSamplerConfig, add_depth_noise, sample_views
from cadgrasp.rendering.camera import RANDOMIZED_VIEWS
from cadgrasp.rendering.fixtures import FixtureSet, sample_fixtures
from cadgrasp.rendering.noise import add_stereo_noise
from cadgrasp.rendering.pointcloud import backproject, to_table, workspace_points
from cadgrasp.seeds import derive_seed
from cadgrasp.structures import DepthView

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
    randomize: bool = field(default=False, metadata={LEGACY: False})
    """Domain randomization: rolled and straight-down cameras, structures beside the table that are not objects, an
    active-stereo camera's depth and workspace-mask edges (``cadgrasp.data.render``); replaces ``noise``'s model."""
    mask_cut: float = field(default=0.3, metadata={LEGACY: 0.3})
    """With ``randomize``: the fraction of views cut by a workspace mask's edge."""

    def sampler(self) -> ViewSamplerConfig:
        """The camera-pose distribution of these views."""
        return RANDOMIZED_VIEWS if self.randomize else ViewSamplerConfig()

    def __post_init__(self) -> None:
        if isinstance(self.views, bool) or not isinstance(self.views, int) or self.views < 1:
            raise ConfigError("RenderConfig", "views", self.views, "must be an integer >= 1")
        if len(self.size) != 2 or min(self.size) < 8:
            raise ConfigError("RenderConfig", "size", self.size, "must be (width, height), each >= 8 px")
        if self.backend not in ("auto", "gl", "raycast"):
            raise ConfigError("RenderConfig", "backend", self.backend, "use auto, gl or raycast")
        check_fields(self, "[0, 1]", "mask_cut")


def view_pose(scene: str, index: int, seed: int = 0, sampler: ViewSamplerConfig | None = None) -> np.ndarray:
    """Camera pose ``T_table_camera`` (4, 4) of view ``index`` of ``scene`` (a scene file stem); ``sampler``: the pose
    distribution (:meth:`RenderConfig.sampler`; default the plain views')."""
    return sample_views(1, derive_seed(seed, scene, "view", index), config=sampler)[0]


def cut_by_mask_edge(view: DepthView, rng: np.random.Generator, scene_points: np.ndarray) -> DepthView:
    """The view with every pixel beyond a random line on the table removed (depth 0, label -1), as a user's
    workspace mask cuts a real image: the line runs 2-20 cm beyond the objects' points ``scene_points`` (n, 3) [m]
    on a random side."""
    yaw = rng.uniform(0, 2 * np.pi)
    d = np.array([np.cos(yaw), np.sin(yaw)])
    limit = float((scene_points[:, :2] @ d).max()) + rng.uniform(0.02, 0.2) if len(scene_points) else 0.3
    H, W = view.depth.shape
    pc, idx = backproject(view)
    beyond = idx[to_table(pc, view.T_table_camera)[:, :2] @ d > limit]
    depth = view.depth.copy().reshape(-1)
    depth[beyond] = 0.0
    seg = None
    if view.segmentation is not None:
        seg = view.segmentation.copy().reshape(-1)
        seg[beyond] = -1
        seg = seg.reshape(H, W)
    return replace(view, depth=depth.reshape(H, W), segmentation=seg)


@dataclass(frozen=True)
class RenderWork:
    """The views of one scene: ``work(name) -> (view files, stats)`` (picklable, for any executor)."""

    root: Path
    config: RenderConfig

    def __call__(self, name: str) -> tuple[list[Path], dict]:
        cfg, layout = self.config, DatasetLayout(self.root)
        scene = load_scene(layout.scene(name))
        r = SceneRenderer(scene, CameraIntrinsics().resized(*cfg.size), backend=cfg.backend, fixtures=cfg.randomize)
        centres = np.array([o.position for o in scene.objects]).reshape(-1, 3)
        out = []
        try:
            for k in range(cfg.views):
                T = view_pose(name, k, cfg.seed, cfg.sampler())
                fixtures = None
                if cfg.randomize:
                    rng = np.random.default_rng(derive_seed(cfg.seed, name, "fixtures", k))
                    fixtures = sample_fixtures(scene, rng, eye=T[:3, 3])
                v = r.render(T, view_index=k, fixtures=fixtures)
                v.scene = layout.scene(name).name
                if cfg.randomize:
                    noise_seed = derive_seed(cfg.seed, name, "noise", k)
                    noisy = add_stereo_noise(v, seed=noise_seed)
                    if not _usable(noisy):  # the structures hide the objects or blind the camera: a view without
                        v = r.render(T, view_index=k, fixtures=FixtureSet())
                        v.scene = layout.scene(name).name
                        noisy = add_stereo_noise(v, seed=noise_seed)
                    v = noisy
                    mask_rng = np.random.default_rng(derive_seed(cfg.seed, name, "mask", k))
                    if mask_rng.uniform() < cfg.mask_cut:
                        objects = v.segmentation is not None and (v.segmentation > 0).any()
                        pts = _object_points(v) if objects else centres
                        v = cut_by_mask_edge(v, mask_rng, pts)
                elif cfg.noise:
                    v = add_depth_noise(v, seed=derive_seed(cfg.seed, name, "noise", k))
                p = layout.view(name, k)
                save_view(v, p)
                out.append(p)
        finally:
            r.close()
        return out, {"views": cfg.views, "backend": r.backend}


def _usable(view: DepthView) -> bool:
    """A randomized view worth training on: some object pixels with depth and most of the image measured."""
    has = view.depth > 0
    return bool((has & (view.segmentation > 0)).any()) and float(has.mean()) >= 0.2


def _object_points(view: DepthView) -> np.ndarray:
    """Table-frame points (n, 3) [m] of the view's object pixels."""
    points, _, labels = workspace_points(view, 0.0)
    return points[labels > 0]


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
