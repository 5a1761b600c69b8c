"""An object-disjoint validation split of a training folder, for choosing stage-1 models and settings.

    python scripts/object_disjoint_split.py data/train SPLIT.json [--min-grasps 130] [--seed 0] [--link TRAIN VAL]

Validation scenes are scenes with grasps none of whose objects appears in any other scene with grasps (taken in a
seeded order until they hold ``--min-grasps`` grasps); the training fold is every other scene with grasps. So no
validation object is ever trained on, and ``data/test`` (its own object split) stays for the final report.
``--link TRAIN VAL`` makes the two folds as folders of symbolic links into the source (scene files, grasps, views,
graspness and IBS labels, the jobs' configs), ready for ``cadgrasp train`` and ``cadgrasp bench models``.
"""

import argparse
import json
import os
import shutil
from pathlib import Path

import numpy as np

LABEL_DIRS = (("grasps", ".npz"), ("ibs", ".npz"), ("views", ""), ("graspness", ""))


def objects_of(scene_file: Path) -> set[str]:
    d = json.loads(scene_file.read_text())
    return {f"{o['asset'].get('set')}/{o['asset'].get('id')}" for o in d["objects"] if o["asset"].get("type") == "mesh"}


def split(root: Path, min_grasps: int, seed: int) -> dict:
    with_grasps = sorted(p.stem for p in (root / "grasps").glob("*.npz"))
    objs = {s: objects_of(root / f"{s}.json") for s in with_grasps}
    n = {s: len(np.load(root / "grasps" / f"{s}.npz", allow_pickle=True)["q"]) for s in with_grasps}
    alone = [s for s in with_grasps if not any(objs[s] & objs[t] for t in with_grasps if t != s)]
    order = np.random.default_rng(seed).permutation(len(alone))
    val: list[str] = []
    for i in order:
        if sum(n[v] for v in val) >= min_grasps:
            break
        val.append(alone[i])
    train = [s for s in with_grasps if s not in val]
    return {
        "source": str(root),
        "rule": f"scenes whose objects appear in no other scene with grasps, seed {seed}, >= {min_grasps} grasps",
        "val": sorted(val),
        "train": train,
        "val_grasps": sum(n[v] for v in val),
        "train_grasps": sum(n[t] for t in train),
    }


def link(root: Path, scenes: list[str], dst: Path) -> None:
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    for f in root.glob("generate-*.json"):
        os.symlink(f.resolve(), dst / f.name)
    for sub, suffix in LABEL_DIRS:
        (dst / sub).mkdir()
        for f in (root / sub).glob("*.json"):  # each job's config and manifest
            os.symlink(f.resolve(), dst / sub / f.name)
        for s in scenes:
            p = root / sub / f"{s}{suffix}"
            if p.exists():
                os.symlink(p.resolve(), dst / sub / p.name)
    for s in scenes:
        os.symlink((root / f"{s}.json").resolve(), dst / f"{s}.json")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("root", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--min-grasps", type=int, default=130)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--link", nargs=2, type=Path, metavar=("TRAIN", "VAL"))
    a = ap.parse_args()
    s = split(a.root, a.min_grasps, a.seed)
    a.out.write_text(json.dumps(s, indent=1) + "\n")
    print(
        f"{len(s['val'])} validation scenes ({s['val_grasps']} grasps), {len(s['train'])} training scenes "
        f"({s['train_grasps']} grasps) -> {a.out}"
    )
    if a.link:
        link(a.root, s["train"], a.link[0])
        link(a.root, s["val"], a.link[1])
        print(f"folds: {a.link[0]}, {a.link[1]}")


if __name__ == "__main__":
    main()
