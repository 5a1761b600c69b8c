"""Retrain the learned stage 1 and ship only what beats the shipped weights on a validation split.

    python scripts/train_stage1.py TRAIN VAL [VAL ...] --runs RUNS [--preset cpu|gpu|ci] [--device cuda]
        [--scene-wrist-steps N] [--ibs-steps N] [--scene-wrist-lr X] [--ibs-lr X] [--init shipped|none]
        [--tasks scene_wrist,ibs] [--max-views N]
        [--ship-to DIR]

TRAIN and VAL: the folds of ``python scripts/object_disjoint_split.py data/train SPLIT.json --link TRAIN VAL`` (or any
two dataset folders with views, graspness and IBS labels). Trains ``scene_wrist`` and ``ibs`` into RUNS (resumable:
rerun the same command), benches the new and the shipped models on each VAL with ``bench models``, ships each group
that beats the shipped one on every VAL (``cadgrasp.bench.release``) into the package's weights (or ``--ship-to
DIR``) with its model card, and writes RUNS/release.json. On a GPU machine: ``--preset gpu --device cuda``. On a
shared CPU machine run it with ``OMP_NUM_THREADS=1``. Several VAL folders: e.g. the plain and the domain-randomized
views of the same validation scenes (a model for real cameras must not get worse on clean ones).
"""

import argparse
import json
from pathlib import Path

from cadgrasp.bench.release import ReleaseConfig, release


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("train", type=Path)
    ap.add_argument("val", type=Path, nargs="+")
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--scene-wrist-steps", type=int, default=None)
    ap.add_argument("--ibs-steps", type=int, default=None)
    ap.add_argument("--scene-wrist-lr", type=float, default=None)
    ap.add_argument("--ibs-lr", type=float, default=None)
    ap.add_argument("--init", default="shipped", choices=["shipped", "none"])
    ap.add_argument("--tasks", default="scene_wrist,ibs")
    ap.add_argument("--max-views", type=int, default=None)
    ap.add_argument("--ship-to", type=Path, default=None, help="ship into DIR/<kind>/ instead of the package")
    a = ap.parse_args()
    steps = {k: v for k, v in (("scene_wrist", a.scene_wrist_steps), ("ibs", a.ibs_steps)) if v is not None}
    lr = {k: v for k, v in (("scene_wrist", a.scene_wrist_lr), ("ibs", a.ibs_lr)) if v is not None}
    cfg = ReleaseConfig(a.preset, a.device, steps, lr, a.init, tuple(a.tasks.split(",")), max_views=a.max_views)
    report = release(a.train, a.val, a.runs, cfg, ship_to=a.ship_to)
    for task, t in report["tasks"].items():
        print(f"{task}: {'shipped' if t['ship'] else 'not shipped'}: {t['why']} ({t['cpu_hours']} CPU-h)")
    print(json.dumps({t: v["ship"] for t, v in report["tasks"].items()}))


if __name__ == "__main__":
    main()
