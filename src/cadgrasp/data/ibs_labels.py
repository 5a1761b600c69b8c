"""IBS labels for a dataset folder: every stored grasp of every scene, resumable.

Layout (see ``docs/formats.md``): ``DIR/<scene>.json`` scenes, ``DIR/grasps/<scene>.npz`` (or ``.json``)
grasps, ``DIR/views/<scene>/view_XXXX.npz`` views, and the output ``DIR/ibs/<scene>.npz``. A scene whose
IBS file exists, is readable and holds one IBS per grasp (and the requested views) is skipped.
"""

import sys
import time
from pathlib import Path

import numpy as np

from cadgrasp.data.render import scene_files
from cadgrasp.errors import CadGraspError, FormatError
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.formats.ibs import load_ibs, save_ibs
from cadgrasp.formats.views import load_view
from cadgrasp.ibs.encoding import visible
from cadgrasp.ibs.labels import IBSLabelConfig, IBSLabeler
from cadgrasp.rendering.pointcloud import CloudConfig, view_to_observation


def grasp_file(folder: Path, stem: str) -> Path | None:
    for suffix in (".npz", ".json"):
        p = folder / "grasps" / f"{stem}{suffix}"
        if p.is_file():
            return p
    return None


def view_files(folder: Path, stem: str, views: str | None) -> list[Path]:
    if views is None:
        return []
    files = sorted((folder / "views" / stem).glob("view_*.npz"))
    if views == "all":
        return files
    want = {int(v) for v in views.split(",") if v.strip()}
    return [f for f in files if int(f.stem.split("_")[1]) in want]


def compute_dataset_ibs(
    folder: str | Path,
    views: str | None = None,
    device: str = "cpu",
    config: IBSLabelConfig | None = None,
    progress: bool = True,
) -> dict:
    folder = Path(folder)
    files = scene_files(folder)
    cfg = config or IBSLabelConfig()
    t0 = time.perf_counter()
    stats = {
        "scenes": len(files),
        "scenes_without_grasps": 0,
        "scenes_skipped": 0,
        "ibs_written": 0,
        "occupied_voxels": [],
        "other_voxels": [],
        "thumb_voxels": [],
        "visible": [],
    }
    label_s = 0.0
    from tqdm import tqdm

    for f in tqdm(files, desc="IBS", unit="scene", disable=not progress, file=sys.stderr):
        gf = grasp_file(folder, f.stem)
        if gf is None:
            stats["scenes_without_grasps"] += 1
            continue
        grasps = load_grasps(gf)
        vfiles = view_files(folder, f.stem, views)
        out = folder / "ibs" / f"{f.stem}.npz"
        if out.is_file():
            try:
                items, vis, names = load_ibs(out)
                if len(items) == len(grasps) and names == [v.name for v in vfiles]:
                    stats["scenes_skipped"] += 1
                    continue
            except FormatError:
                pass
        if len(grasps) == 0:
            continue
        scene = load_scene(f)
        t = time.perf_counter()
        items = IBSLabeler(scene, grasps.hand, cfg, device).label(grasps)
        label_s += time.perf_counter() - t
        vis = None
        if vfiles:
            vis = np.zeros((len(vfiles), len(items)), dtype=bool)
            for vi, vf in enumerate(vfiles):
                cloud = view_to_observation(load_view(vf), CloudConfig(), seed=vi).points_table
                vis[vi] = [visible(it, cloud) for it in items]
            stats["visible"].append(float(vis.mean()))
        save_ibs(out, items, vis, [v.name for v in vfiles])
        stats["ibs_written"] += len(items)
        for it in items:
            stats["occupied_voxels"].append(len(it.occupancy))
            stats["other_voxels"].append(len(it.other))
            stats["thumb_voxels"].append(len(it.thumb))
    if stats["scenes_without_grasps"] == len(files):
        raise CadGraspError(f"no scene in {folder} has a grasp file (expected {folder}/grasps/<scene>.npz)")
    summary = {k: v for k, v in stats.items() if not isinstance(v, list)}
    for k in ("occupied_voxels", "other_voxels", "thumb_voxels"):
        summary[f"mean_{k}"] = float(np.mean(stats[k])) if stats[k] else None
    summary["with_thumb_and_other_contact"] = (
        float(np.mean([(o > 0) and (t > 0) for o, t in zip(stats["other_voxels"], stats["thumb_voxels"])]))
        if stats["thumb_voxels"]
        else None
    )
    summary["visible_fraction"] = float(np.mean(stats["visible"])) if stats["visible"] else None
    summary["labels_per_second"] = stats["ibs_written"] / label_s if label_s else None
    summary["wall_s"] = time.perf_counter() - t0
    summary["device"] = device
    return summary
