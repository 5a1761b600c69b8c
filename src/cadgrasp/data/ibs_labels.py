"""Job ``ibs``: sparse IBS labels of every stored grasp of every scene, ``<root>/ibs/<scene>.npz`` (resumable).

Inputs per scene (see ``docs/formats.md``): the scene file, its grasp file and, when ``views`` is set, the
chosen view files, whose clouds give per-view visibility flags. View ``k``'s cloud is drawn from
``derive_seed(seed, scene, "cloud", k)`` (:mod:`cadgrasp.seeds`), so its flags do not depend on which other
views were chosen. The job runner (:mod:`cadgrasp.data.jobs`) redoes a scene whose inputs changed and
refuses a folder labelled with another config (another grid resolution, say): labels never go stale.
"""

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from cadgrasp.data.executor import Executor
from cadgrasp.data.jobs import JobRunner, Progress
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import CadGraspError, ConfigError
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.formats.ibs import save_ibs
from cadgrasp.formats.views import load_view
from cadgrasp.ibs.encoding import visible
from cadgrasp.ibs.labels import IBSLabelConfig, IBSLabeler
from cadgrasp.rendering.pointcloud import CloudConfig, view_to_observation
from cadgrasp.seeds import derive_seed

JOB_VERSION = 2
"""2: the config is hashed and view clouds are seeded by view index (1 by position in the chosen list)."""


def parse_views(views: str | None) -> str | None:
    """``None``/``""`` (no visibility flags), ``"all"``, or a normalized comma list of view indices."""
    if views is None or views.strip() in ("", "none"):
        return None
    if views.strip() == "all":
        return "all"
    try:
        idx = sorted({int(v) for v in views.split(",") if v.strip()})
    except ValueError:
        raise ConfigError("IBSDatasetConfig", "views", views, "use 'all' or a comma list of view indices") from None
    if not idx or idx[0] < 0:
        raise ConfigError("IBSDatasetConfig", "views", views, "view indices must be integers >= 0")
    return ",".join(map(str, idx))


@dataclass(frozen=True)
class IBSDatasetConfig:
    labels: IBSLabelConfig = field(default_factory=IBSLabelConfig)
    """The IBS rule and its grid (``labels.grid.resolution`` voxels per axis)."""
    views: str | None = None
    """Views whose visibility flags are stored: None, ``all`` or a comma list of indices."""
    cloud: CloudConfig = field(default_factory=CloudConfig)
    """The observation cloud of each view (visibility is tested against it)."""
    seed: int = 0
    """Run seed of the view clouds."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "views", parse_views(self.views))

    def with_resolution(self, resolution: int) -> "IBSDatasetConfig":
        return replace(self, labels=replace(self.labels, grid=replace(self.labels.grid, resolution=resolution)))


def grasp_file(folder: Path, stem: str) -> Path | None:
    """Compatibility wrapper: :meth:`DatasetLayout.find_grasps`."""
    return DatasetLayout(Path(folder)).find_grasps(stem)


def chosen_views(layout: DatasetLayout, scene: str, views: str | None) -> list[Path]:
    """The scene's view files that ``views`` (normalized by :func:`parse_views`) selects."""
    if views is None:
        return []
    files = layout.list_views(scene)
    if views == "all":
        return files
    want = {int(v) for v in views.split(",")}
    return [f for f in files if layout.view_index(f) in want]


@dataclass(frozen=True)
class IBSWork:
    """The IBS labels of one scene: ``work(name) -> ([ibs file] or [], stats)`` (picklable, for any executor)."""

    root: Path
    config: IBSDatasetConfig
    device: str = "cpu"

    def __call__(self, name: str) -> tuple[list[Path], dict]:
        cfg, layout, device = self.config, DatasetLayout(self.root), self.device
        gf = layout.find_grasps(name)
        stats: dict = {"has_grasps": gf is not None, "ibs": 0, "label_s": 0.0}
        grasps = load_grasps(gf) if gf is not None else None
        if grasps is None or len(grasps) == 0:
            return [], stats
        t = time.perf_counter()
        items = IBSLabeler(load_scene(layout.scene(name)), grasps.hand, cfg.labels, device).label(grasps)
        stats["label_s"] = time.perf_counter() - t
        vfiles = chosen_views(layout, name, cfg.views)
        vis = None
        if vfiles:
            vis = np.zeros((len(vfiles), len(items)), dtype=bool)
            for vi, vf in enumerate(vfiles):
                seed = derive_seed(cfg.seed, name, "cloud", layout.view_index(vf))
                cloud = view_to_observation(load_view(vf), cfg.cloud, seed=seed).points_table
                vis[vi] = [visible(it, cloud) for it in items]
            stats["visible"] = float(vis.mean())
        out = layout.ibs(name)
        save_ibs(out, items, vis, [v.name for v in vfiles])
        stats.update(
            ibs=len(items),
            occupied_voxels=[len(it.occupancy) for it in items],
            other_voxels=[len(it.other) for it in items],
            thumb_voxels=[len(it.thumb) for it in items],
        )
        return [out], stats


def compute_dataset_ibs(
    folder: str | Path,
    config: IBSDatasetConfig | None = None,
    device: str = "cpu",
    progress: Progress | None = None,
    overwrite: bool = False,
    executor: Executor | None = None,
) -> dict:
    """IBS labels of every grasp of every scene of the dataset ``folder``; returns the job summary.
    ``executor`` (:mod:`cadgrasp.data.executor`) labels the scenes elsewhere (Ray) with the same files."""
    layout = DatasetLayout(Path(folder))
    cfg = config or IBSDatasetConfig()
    names = layout.scene_names()
    if not any(layout.find_grasps(s) for s in names):
        raise CadGraspError(
            f"no scene in {layout.root} has a grasp file (expected {layout.grasps(names[0])}); "
            "make them with `cadgrasp synth`"
        )

    def inputs(scene: str) -> list[Path]:
        gf = layout.find_grasps(scene)
        return [layout.scene(scene), *([gf] if gf else []), *chosen_views(layout, scene, cfg.views)]

    runner = JobRunner(layout, "ibs", JOB_VERSION, cfg, names, inputs, overwrite=overwrite, progress=progress)

    runner.run(IBSWork(layout.root, cfg, device), executor)
    st = runner.stats()
    summary: dict = {
        "scenes": len(names),
        "scenes_without_grasps": sum(not v["has_grasps"] for v in st.values()),
        "ibs": sum(v["ibs"] for v in st.values()),
        "resolution": cfg.labels.grid.resolution,
    }
    lists = {
        k: [x for v in st.values() for x in v.get(k, [])] for k in ("occupied_voxels", "other_voxels", "thumb_voxels")
    }
    for k, xs in lists.items():
        summary[f"mean_{k}"] = float(np.mean(xs)) if xs else None
    pairs = list(zip(lists["other_voxels"], lists["thumb_voxels"]))
    summary["with_thumb_and_other_contact"] = float(np.mean([o > 0 and t > 0 for o, t in pairs])) if pairs else None
    vis = [v["visible"] for v in st.values() if "visible" in v]
    summary["visible_fraction"] = float(np.mean(vis)) if vis else None
    s = runner.finish(summary)
    done = [st[k] for k in runner.todo if k in st]
    label_s = sum(v["label_s"] for v in done)
    s["ibs_written"] = sum(v["ibs"] for v in done)
    s["labels_per_second"] = s["ibs_written"] / label_s if label_s else None
    s["device"] = device
    s["out"] = str(layout.ibs_dir)
    return s
