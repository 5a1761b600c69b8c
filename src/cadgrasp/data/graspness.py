"""DexGraspNet 2.0 graspness and objectness labels of rendered views (official section 3, see ``docs/graspness.md``).

Rule, per scene:

1. Every grasp in the scene's grasp file has a grasp point b (its stored ``point``, else computed with
   :mod:`cadgrasp.ibs.grasp_point` from the target's surface samples) and a target object (its ``target``,
   else the object nearest to b).
2. Each object gets ``surface_points`` (1,000) area-uniform samples x of its collision geoms, drawn once per
   scene from ``numpy.random.default_rng(seed)`` (seed 0), objects in scene order.
   Per-object graspness: g(x) = sum over the object's grasps of 10^(-150 ||x - b||) (b, x in metres), so a
   grasp adds 1 at its point, 0.03 at 1 cm and 0.001 at 2 cm.
3. A view pixel with segment k + 1 (object k) takes g of the nearest sample of object k within 1.5 cm of its
   back-projected point, else 0. Table, background and depth-less pixels get 0. Objectness = segment > 0.

The network regresses log(g + 1e-3); that transform is the training code's business, labels store g.

Label files ``<root>/graspness/<scene>/view_XXXX.npz`` (job ``graspness``, :mod:`cadgrasp.data.jobs`;
format ``cadgrasp.graspness`` v1), one per view file:

| array | meaning |
|---|---|
| ``graspness`` | (H, W) float32 g per pixel (float32, not float16: sums over many grasps can pass float16's 65,504) |
| ``objectness`` | (H, W) bool, segmentation > 0 |
| ``num_grasps`` | grasps of the scene that contributed (0 for scenes without a grasp file) |
| ``surface_seed``, ``surface_points`` | the surface sampling (seed, samples per object) |
| ``decay_per_m``, ``transfer_radius_m`` | the rule's constants (150 / m, 0.015 m) |
| ``*_sha256`` | sha256 of the grasps (""  without a file), view and scene files: ``grasps_``, ``view_``, ``scene_`` |
| ``scene``, ``view`` | scene file stem (or scene name), view file name |
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from cadgrasp.data.executor import Executor
from cadgrasp.data.jobs import JobRunner, Progress, file_sha256
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import CadGraspError
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.formats.graspness import GraspnessLabel, save_graspness
from cadgrasp.formats.views import load_view
from cadgrasp.ibs.grasp_point import grasp_point_from_surface, palm_axis
from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.rendering.pointcloud import backproject, to_table
from cadgrasp.scenes.mjcf_scene import object_bodies
from cadgrasp.scenes.surface import sample_geoms, static_scene_model
from cadgrasp.structures import DepthView, GraspSet, Observation, Scene

POSITIVE_THRESHOLD = 0.01
"""Graspness above which an object pixel counts as graspable in the summary (the official candidate threshold)."""


@dataclass(frozen=True)
class GraspnessConfig:
    surface_points: int = 1000
    """Area-uniform samples per object (the official 1,000)."""
    seed: int = 0
    """Seed of the surface sampling; fixed so labels are reproducible and resumed runs agree."""
    decay_per_m: float = 150.0
    """g(x) = sum 10^(-decay ||x - b||), ||.|| in metres."""
    transfer_radius_m: float = 0.015
    """A view point takes the graspness of the nearest same-object sample within this distance, else 0."""
    chunk: int = 1 << 20
    """Surface-point x grasp pairs per distance block (memory ~ 16 bytes each)."""

    def __post_init__(self) -> None:
        if self.surface_points < 1 or self.decay_per_m <= 0 or self.transfer_radius_m <= 0 or self.chunk < 1:
            raise CadGraspError(f"invalid graspness config {self}")


def object_graspness(
    surface_points: np.ndarray, grasp_points: np.ndarray, decay_per_m: float = 150.0, chunk: int = 1 << 20
) -> np.ndarray:
    """g (P,) at surface points (P, 3) [m]: the sum over grasp points (G, 3) [m] of 10^(-decay ||x - b||)."""
    x = np.asarray(surface_points, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(grasp_points, dtype=np.float64).reshape(-1, 3)
    g = np.zeros(len(x))
    step = max(1, chunk // max(1, len(x)))
    for s in range(0, len(b), step):
        d = cdist(x, b[s : s + step])  # (P, step) [m]
        g += np.exp(d * (-decay_per_m * np.log(10.0))).sum(1)  # 10^(-k d); exp is ~3x faster than power
    return g


def sample_object_surfaces(scene: Scene, n: int, seed: int) -> list[np.ndarray]:
    """Per scene object, n area-uniform samples (n, 3) [m] of its collision geoms, table frame.

    One generator for the whole scene, objects in scene order (as ``ScenePoints.sample_objects``, without
    its farthest-point scene set, which labels do not need).
    """
    m, d = static_scene_model(scene)
    rng = np.random.default_rng(seed)
    return [sample_geoms(m, d, np.flatnonzero(m.geom_bodyid == b), n, rng)[0] for b in object_bodies(m, scene)]


class SceneGraspness:
    """Per-object surface samples, their graspness and KD-trees for one scene; labels any view of it."""

    def __init__(self, scene: Scene, grasps: GraspSet | None, config: GraspnessConfig | None = None) -> None:
        self.cfg = cfg = config or GraspnessConfig()
        self.scene = scene
        self.surfaces = sample_object_surfaces(scene, cfg.surface_points, cfg.seed) if scene.objects else []
        self.trees = [cKDTree(s) for s in self.surfaces]
        self.grasp_points = np.zeros((0, 3))
        self.grasp_targets = np.zeros(0, dtype=int)
        if grasps is not None and len(grasps) and scene.objects:
            self.grasp_points, self.grasp_targets = self._points_and_targets(grasps)
        self.values = [
            object_graspness(s, self.grasp_points[self.grasp_targets == k], cfg.decay_per_m, cfg.chunk)
            for k, s in enumerate(self.surfaces)
        ]
        """Per object, g (P,) at its surface samples."""

    @property
    def num_grasps(self) -> int:
        return len(self.grasp_points)

    def _points_and_targets(self, grasps: GraspSet) -> tuple[np.ndarray, np.ndarray]:
        names = self.scene.object_names()
        given = grasps.target if grasps.target is not None else [None] * len(grasps)
        targets = np.array([names.index(t) if t in names else -1 for t in given], dtype=int)
        if grasps.point is not None:
            pts = np.asarray(grasps.point, dtype=np.float64)
        else:
            pts = self._compute_points(grasps, targets)
        unknown = targets < 0
        if unknown.any():  # no (known) target: the object whose surface is nearest to the grasp point
            dist = np.stack([t.query(pts[unknown])[0] for t in self.trees], 1)
            targets[unknown] = np.argmin(dist, 1)
        return pts, targets

    def _compute_points(self, grasps: GraspSet, targets: np.ndarray) -> np.ndarray:
        hand = HandModel(grasps.hand, dtype=torch.float64)
        pts = np.zeros((len(grasps), 3))
        for s in range(0, len(grasps), 4096):  # bounded FK memory for large grasp files
            c, a = palm_axis(hand, grasps.T_table_wrist[s : s + 4096], grasps.q[s : s + 4096])
            for i in range(len(c)):
                k = targets[s + i]
                if k < 0:  # as IBSLabeler: the object nearest to the palm centre
                    k = int(np.argmin([t.query(c[i])[0] for t in self.trees]))
                pts[s + i] = grasp_point_from_surface(c[i], a[i], self.surfaces[k])
        return pts

    def label_view(self, view: DepthView) -> tuple[np.ndarray, np.ndarray]:
        """Graspness (H, W) float32 and objectness (H, W) bool of one view of this scene."""
        if view.segmentation is None:
            raise CadGraspError(
                f"view {view.view_index} of {view.scene}: graspness labels need the rendered segmentation "
                "(real-camera views have none); render the scene with `cadgrasp scenes render`"
            )
        seg = view.segmentation
        H, W = seg.shape
        graspness = np.zeros(H * W, dtype=np.float32)
        pc, idx = backproject(view)
        pt = to_table(pc, view.T_table_camera)
        label = seg.reshape(-1)[idx]
        if label.max(initial=0) > len(self.surfaces):
            raise CadGraspError(
                f"view {view.view_index} of {view.scene}: segment {int(label.max())} but the scene has "
                f"{len(self.surfaces)} objects; is this view of another scene?"
            )
        for k, (tree, g) in enumerate(zip(self.trees, self.values)):
            on = np.flatnonzero(label == k + 1)
            if not len(on) or not g.any():
                continue
            d, j = tree.query(pt[on], distance_upper_bound=self.cfg.transfer_radius_m)
            hit = np.isfinite(d)  # misses come back as inf with j == len(points)
            graspness[idx[on[hit]]] = g[j[hit]]
        return graspness.reshape(H, W), seg > 0


def scene_graspness(
    scene: Scene, grasps: GraspSet | None, views: list[DepthView], config: GraspnessConfig | None = None
) -> list[GraspnessLabel]:
    """Labels of every view of one scene; ``grasps`` None or empty gives all-zero graspness."""
    sg = SceneGraspness(scene, grasps, config)
    out = []
    for v in views:
        g, o = sg.label_view(v)
        out.append(
            GraspnessLabel(
                g,
                o,
                sg.num_grasps,
                sg.cfg.seed,
                sg.cfg.surface_points,
                sg.cfg.decay_per_m,
                sg.cfg.transfer_radius_m,
                scene=scene.name,
                view=DatasetLayout.view_name(v.view_index),
            )
        )
    return out


def labels_for_observation(obs: Observation, label: GraspnessLabel) -> tuple[np.ndarray, np.ndarray]:
    """Graspness (N,) float32 and objectness (N,) bool of each point of a cloud drawn from the label's view."""
    if obs.pixel_index is None:
        raise CadGraspError(
            f"observation {obs.source!r} has no pixel_index, so its points cannot be matched to label pixels; "
            "make it from the view with cadgrasp.rendering.view_to_observation"
        )
    idx = np.asarray(obs.pixel_index, dtype=np.int64)
    size = label.graspness.size
    if len(idx) and (idx.min() < 0 or idx.max() >= size):
        raise CadGraspError(
            f"observation {obs.source!r}: pixel index {int(idx.max())} outside the {label.graspness.shape} "
            "label; is the label of another view or resolution?"
        )
    g = label.graspness.reshape(-1)[idx]
    o = label.objectness.reshape(-1)[idx]
    if obs.labels is not None and not np.array_equal(np.asarray(obs.labels) > 0, o):
        raise CadGraspError(
            f"observation {obs.source!r}: its segmentation disagrees with the label's objectness; "
            "is the label of another view?"
        )
    return g, o


JOB_VERSION = 1


@dataclass(frozen=True)
class GraspnessWork:
    """The labels of every view of one scene: ``work(name) -> (label files, stats)`` (picklable, any executor)."""

    root: Path
    config: GraspnessConfig

    def __call__(self, name: str) -> tuple[list[Path], dict]:
        cfg, layout = self.config, DatasetLayout(self.root)
        vfiles = layout.list_views(name)
        gf = layout.find_grasps(name)
        stats = {"views": len(vfiles), "has_grasps": gf is not None, "grasps": 0, "object_px": 0, "positive_px": 0}
        if not vfiles:
            return [], stats
        g_sha = file_sha256(gf) if gf is not None else ""
        s_sha = file_sha256(layout.scene(name))
        sg = SceneGraspness(load_scene(layout.scene(name)), load_grasps(gf) if gf is not None else None, cfg)
        stats["grasps"] = sg.num_grasps
        out = []
        for vf in vfiles:
            g, o = sg.label_view(load_view(vf))
            k = layout.view_index(vf)
            label = GraspnessLabel(
                g,
                o,
                sg.num_grasps,
                cfg.seed,
                cfg.surface_points,
                cfg.decay_per_m,
                cfg.transfer_radius_m,
                g_sha,
                file_sha256(vf),
                s_sha,
                name,
                vf.name,
            )
            p = layout.graspness(name, k)
            save_graspness(p, label)
            out.append(p)
            stats["object_px"] += int(o.sum())
            stats["positive_px"] += int((g > POSITIVE_THRESHOLD).sum())
        return out, stats


def compute_dataset_graspness(
    folder: str | Path,
    progress: Progress | None = None,
    config: GraspnessConfig | None = None,
    overwrite: bool = False,
    executor: Executor | None = None,
) -> dict:
    """Label every view ``views/<scene>/view_XXXX.npz`` of the dataset into ``graspness/<scene>/``, resumably.

    The job runner (:mod:`cadgrasp.data.jobs`) redoes a scene when its scene, grasp or view files changed
    (sha256) and refuses a folder labelled with another config. Scenes without a grasp file get all-zero
    graspness; scenes without views are recorded with no labels (and redone once they have views).
    ``executor`` (:mod:`cadgrasp.data.executor`) labels the scenes elsewhere (Ray) with the same files.
    """
    layout = DatasetLayout(Path(folder))
    cfg = config or GraspnessConfig()
    names = layout.scene_names()
    if not any(layout.list_views(s) for s in names):
        raise CadGraspError(
            f"no scene in {layout.root} has views (expected {layout.view(names[0], 0)} and so on); "
            "render them with `cadgrasp scenes render`"
        )

    def inputs(scene: str) -> list[Path]:
        gf = layout.find_grasps(scene)
        return [layout.scene(scene), *([gf] if gf is not None else []), *layout.list_views(scene)]

    runner = JobRunner(layout, "graspness", JOB_VERSION, cfg, names, inputs, overwrite=overwrite, progress=progress)
    runner.run(GraspnessWork(layout.root, cfg), executor)
    st = runner.stats()
    object_px = sum(v["object_px"] for v in st.values())
    positive_px = sum(v["positive_px"] for v in st.values())
    s = runner.finish(
        {
            "scenes": len(names),
            "scenes_without_grasps": sum(not v["has_grasps"] for v in st.values()),
            "scenes_without_views": sum(v["views"] == 0 for v in st.values()),
            "grasps_used": sum(v["grasps"] for v in st.values()),
            "object_pixel_fraction_graspable": positive_px / object_px if object_px else None,
        }
    )
    done, skipped = set(runner.todo), set(runner.skipped)
    s["views_labelled"] = sum(v["views"] for k, v in st.items() if k in done)
    s["views_skipped"] = sum(v["views"] for k, v in st.items() if k in skipped)
    s["out"] = str(layout.graspness_dir)
    return s
