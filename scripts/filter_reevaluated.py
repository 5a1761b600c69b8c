"""Copy a dataset keeping only the grasps an independent re-evaluation passed (issue 12: labels only from grasps
that lift and hold their target), with their IBS labels, and recompute the graspness labels from what is kept.

    python scripts/filter_reevaluated.py SRC --verdicts RUN --out DST [--mode strict] [--scenes A,B,...]

RUN is the output folder of ``scripts/reevaluate_grasps.py SRC --out RUN`` (``RUN/<scene>.<mode>.json``). For each
scene of SRC with verdicts (and in ``--scenes`` when given) DST gets the scene file, its views, the grasps whose
record says ``success`` (in strict mode: the target lifted and held), the IBS labels of those grasps (their
``grasp_index`` renumbered, the visibility matrix cut to them) and graspness labels recomputed from the kept
grasps. A scene left with no grasp is copied without grasp, IBS and graspness files. For old data sets such as
``data/train_small``, whose stored "successes" include grasps that lifted another object (issue 12).
"""

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

from cadgrasp.data.graspness import compute_dataset_graspness
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.formats import load_grasps, save_grasps
from cadgrasp.formats.ibs import load_ibs, save_ibs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src", type=Path)
    ap.add_argument("--verdicts", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--mode", default="strict", choices=("strict", "protocol"))
    ap.add_argument("--scenes", default=None, help="comma-separated scenes (default: every scene with verdicts)")
    a = ap.parse_args()
    src, dst = DatasetLayout(a.src), DatasetLayout(a.out)
    wanted = set(a.scenes.split(",")) if a.scenes else None
    a.out.mkdir(parents=True, exist_ok=True)
    for cfg in a.src.glob("generate-*.json"):
        shutil.copy2(cfg, a.out / cfg.name)
    if (a.src / "views" / "config.json").exists():
        (a.out / "views").mkdir(exist_ok=True)
        shutil.copy2(a.src / "views" / "config.json", a.out / "views" / "config.json")
    if (a.src / "ibs" / "config.json").exists():
        (a.out / "ibs").mkdir(exist_ok=True)
        shutil.copy2(a.src / "ibs" / "config.json", a.out / "ibs" / "config.json")
    totals = {"grasps": 0, "kept": 0, "ibs_kept": 0, "scenes": 0}
    for scene in src.scene_names():
        verdicts = a.verdicts / f"{scene}.{a.mode}.json"
        gfile = src.find_grasps(scene)
        if (wanted is not None and scene not in wanted) or not verdicts.exists() or gfile is None:
            continue
        records = json.loads(verdicts.read_text())["records"]
        ok = np.array(sorted(r["index"] for r in records if r["success"]), dtype=int)
        g = load_grasps(gfile)
        totals["grasps"] += len(g)
        totals["kept"] += len(ok)
        totals["scenes"] += 1
        shutil.copy2(a.src / f"{scene}.json", a.out / f"{scene}.json")
        if (a.src / "views" / scene).is_dir():
            shutil.copytree(a.src / "views" / scene, a.out / "views" / scene, dirs_exist_ok=True)
        if not len(ok):
            continue
        dst.grasps(scene).parent.mkdir(parents=True, exist_ok=True)
        save_grasps(g.subset(ok), dst.grasps(scene))
        if src.ibs(scene).is_file():
            items, visible, views = load_ibs(src.ibs(scene))
            renumber = {int(old): new for new, old in enumerate(ok)}
            keep = [i for i, it in enumerate(items) if it.grasp_index in renumber]
            kept = []
            for i in keep:
                it = items[i]
                it.grasp_index = renumber[it.grasp_index]
                kept.append(it)
            totals["ibs_kept"] += len(kept)
            if kept:
                save_ibs(dst.ibs(scene), kept, visible[:, keep] if visible is not None else None, views)
        print(f"{scene}: {len(ok)}/{len(g)} grasps kept ({a.mode} re-evaluation)", flush=True)
    print(compute_dataset_graspness(a.out), flush=True)
    print(json.dumps(totals), flush=True)


if __name__ == "__main__":
    main()
