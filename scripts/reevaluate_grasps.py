"""Re-evaluate every stored grasp of a dataset with the evaluator of ``cadgrasp eval`` (issue 12's bar: >= 99 %
in protocol mode), in protocol and strict mode, one scene at a time.

    python scripts/reevaluate_grasps.py DIR --out RUN [--modes protocol,strict] [--workers N]

Per scene the verdicts go to ``RUN/<scene>.<mode>.json`` (atomic; a rerun skips scenes already done), the totals
to ``RUN/summary.json`` and stdout, protocol mode with the bar (``bar``, ``met``). A stored grasp passed synthesis'
validation (strict lift, target held, perturbation-robust), so anything below 100 % here measures how reproducible
a verdict is.
"""

import argparse
import json
import time
from pathlib import Path

from cadgrasp.atomic import atomic_write_json
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.sim_eval import EvalConfig, evaluate_grasps

PROTOCOL_BAR = 0.99


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--modes", default="protocol,strict")
    ap.add_argument("--workers", type=int, default=1)
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    totals: dict[str, dict] = {}
    t0 = time.perf_counter()
    layout = DatasetLayout(a.data)
    for scene_name in layout.scene_names():
        gfile = layout.find_grasps(scene_name)
        if gfile is None:
            continue
        scene = grasps = None
        for mode in a.modes.split(","):
            dst = a.out / f"{scene_name}.{mode}.json"
            if not dst.exists():
                if scene is None:
                    scene, grasps = load_scene(layout.scene(scene_name)), load_grasps(gfile)
                res = evaluate_grasps(scene, grasps, EvalConfig(mode=mode, n_workers=a.workers))
                atomic_write_json(dst, res.to_dict())
            d = json.loads(dst.read_text())
            recs = d["records"]
            t = totals.setdefault(mode, {"grasps": 0, "success": 0, "target_lifted": 0, "held": 0, "failed": []})
            t["grasps"] += len(recs)
            t["success"] += sum(bool(r["success"]) for r in recs)
            t["target_lifted"] += sum(bool(r.get("target_lifted")) for r in recs)
            t["held"] += sum(bool(r.get("held")) for r in recs)
            t["failed"] += [f"{scene_name}#{r['index']}: {r.get('reason')}" for r in recs if not r["success"]]
            print(f"{scene_name} {mode}: {sum(bool(r['success']) for r in recs)}/{len(recs)}", flush=True)
    for mode, t in totals.items():
        t["success_rate"] = t["success"] / max(t["grasps"], 1)
        if mode == "protocol":  # issue 12's bar for re-evaluated stored grasps
            t["bar"] = PROTOCOL_BAR
            t["met"] = t["success_rate"] >= PROTOCOL_BAR
    summary = {"data": str(a.data), "modes": totals, "wall_s": time.perf_counter() - t0}
    atomic_write_json(a.out / "summary.json", summary)
    print(json.dumps({m: {k: v for k, v in t.items() if k != "failed"} for m, t in totals.items()}, indent=1))


if __name__ == "__main__":
    main()
