"""Make a validation folder from a training set: a few scenes per density, a few stored grasps per scene.

Settings are chosen on such a folder (``cadgrasp bench oracle OUT ...``), never on data/test. Scenes are drawn
among those with stored grasps, per density with one seed; each keeps at most ``--per-scene`` of its grasps,
evenly spaced in file order. ``--exclude DIR`` leaves out scenes that DIR holds (a second, disjoint draw).

Run: python scripts/make_validation_set.py data/train OUT [--per-scene 4] [--seed 7] [--dense 4 --random 8 --loose 4]
     [--exclude OTHER]
Writes OUT/<scene>.json, OUT/grasps/<scene>.npz and the source's generate-<density>.*.json (docs/formats.md).
"""

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

from cadgrasp.formats import load_grasps, save_grasps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source")
    ap.add_argument("out")
    ap.add_argument("--per-scene", type=int, default=4)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--dense", type=int, default=4)
    ap.add_argument("--random", type=int, default=8)
    ap.add_argument("--loose", type=int, default=4)
    ap.add_argument("--exclude", default=None, help="a folder whose scenes are left out")
    a = ap.parse_args()
    src, out = Path(a.source), Path(a.out)
    if not (src / "grasps").is_dir():
        sys.exit(f"{src} has no grasps/ folder: make its grasps with `cadgrasp synth {src}` first")
    if (out / "grasps").exists() and any((out / "grasps").iterdir()):
        sys.exit(f"{out}/grasps is not empty: choose a new folder")
    excluded = {p.stem for p in Path(a.exclude).glob("*.json")} if a.exclude else set()
    rng = np.random.default_rng(a.seed)
    (out / "grasps").mkdir(parents=True, exist_ok=True)
    for f in src.glob("generate-*.json"):
        shutil.copy(f, out / f.name)
    total = 0
    for density, n in (("dense", a.dense), ("random", a.random), ("loose", a.loose)):
        stems = sorted(p.stem for p in (src / "grasps").glob(f"{density}_*.npz"))
        stems = [s for s in stems if len(load_grasps(src / "grasps" / f"{s}.npz")) > 0]
        drawn = sorted(rng.choice(stems, min(n, len(stems)), replace=False)) if stems else []
        for s in drawn:
            if s in excluded:
                continue
            g = load_grasps(src / "grasps" / f"{s}.npz")
            idx = np.unique(np.linspace(0, len(g) - 1, min(a.per_scene, len(g))).round().astype(int))
            save_grasps(g.subset(idx), out / "grasps" / f"{s}.npz")
            shutil.copy(src / f"{s}.json", out / f"{s}.json")
            total += len(idx)
            print(f"{s}: {len(idx)} of {len(g)} grasps")
    print(f"{total} grasps in {out}")


if __name__ == "__main__":
    main()
