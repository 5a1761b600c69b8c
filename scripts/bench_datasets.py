"""Samples/s of the stage-1 training datasets (``docs/datasets.md``) on a copy of a committed dataset.

    python scripts/bench_datasets.py [--src data/train_small] [--work /tmp/cadgrasp_ds_bench] [--scenes 2]
        [--views 4] [--size 640 480] [--samples 40] [--threads 2] [--workers 0]

Copies the first ``--scenes`` scenes and their grasp files of ``--src`` into ``--work`` (never writes into
``--src``), renders ``--views`` views per scene, labels graspness and IBS there (resumable: a second run
reuses them), then times ``--samples`` samples of each dataset, cold (empty cache: the first pass reads the
files) and warm (cache filled), in this process or through a DataLoader with ``--workers`` workers. Prints one
JSON object.
"""

import argparse
import json
import shutil
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from cadgrasp.data.datasets import (
    GraspPoseConfig,
    GraspPoseDataset,
    IBSGridConfig,
    IBSGridDataset,
    ViewCloudConfig,
    ViewCloudDataset,
)
from cadgrasp.data.graspness import compute_dataset_graspness
from cadgrasp.data.ibs_labels import IBSDatasetConfig, compute_dataset_ibs
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.render import RenderConfig, render_scenes


def prepare(src: Path, work: Path, scenes: int, views: int, size: tuple[int, int]) -> None:
    s, w = DatasetLayout(src), DatasetLayout(work)
    work.mkdir(parents=True, exist_ok=True)
    w.grasps_dir.mkdir(exist_ok=True)
    for name in s.scene_names()[:scenes]:
        if not w.scene(name).is_file():
            shutil.copy(s.scene(name), w.scene(name))
            shutil.copy(s.find_grasps(name), w.grasps_dir / s.find_grasps(name).name)
    render_scenes(work, RenderConfig(views=views, size=size))
    compute_dataset_graspness(work)
    compute_dataset_ibs(work, IBSDatasetConfig(views="all"))


def samples_per_second(ds, samples: int, workers: int) -> dict:
    """Cold (first pass over the files) and warm (cache filled) samples/s, ``samples`` samples each."""
    out = {}
    for phase, epoch in (("cold", 0), ("warm", 1)):
        ds.set_epoch(epoch)
        idx = [i % len(ds) for i in range(samples)]
        t = time.perf_counter()
        if workers:
            for _ in DataLoader(torch.utils.data.Subset(ds, idx), batch_size=None, num_workers=workers):
                pass
        else:
            for i in idx:
                ds[i]
        out[f"{phase}_samples_per_s"] = round(samples / (time.perf_counter() - t), 2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", type=Path, default=Path("data/train_small"))
    ap.add_argument("--work", type=Path, default=Path("/tmp/cadgrasp_ds_bench"))
    ap.add_argument("--scenes", type=int, default=2)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--size", type=int, nargs=2, default=(640, 480))
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--workers", type=int, default=0)
    a = ap.parse_args()
    if a.work.resolve() == a.src.resolve():
        raise SystemExit("--work must be another folder than --src (the bench renders and labels into it)")
    torch.set_num_threads(a.threads)
    t = time.perf_counter()
    prepare(a.src, a.work, a.scenes, a.views, tuple(a.size))
    report = {"prepare_s": round(time.perf_counter() - t, 1), "threads": a.threads, "workers": a.workers}
    for name, ds in (
        ("view_cloud_20k", ViewCloudDataset(a.work, ViewCloudConfig())),
        ("grasp_pose_20k_64", GraspPoseDataset(a.work, GraspPoseConfig())),
        ("ibs_grid_40k_16", IBSGridDataset(a.work, IBSGridConfig())),
    ):
        report[name] = {"items": len(ds), **samples_per_second(ds, a.samples, a.workers)}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
