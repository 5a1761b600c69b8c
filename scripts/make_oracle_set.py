"""Make an oracle-benchmark set: one upright box per scene, a hand-designed LEAP top grasp of it,
kept only if the simulator confirms it in both evaluator modes.

Box half-extents: x (the gripped width) U[1.5, 3.0] cm, y U[1.5, 3.5] cm, z U[3.5, 7.0] cm; random yaw;
position within 10 cm of the origin. Grip depth U[1.5, 3.0] cm below the top.

Run: python scripts/make_oracle_set.py OUT [--count 12] [--seed 0]
Writes OUT/<scene>.json and OUT/grasps/<scene>.npz (the dataset layout of docs/formats.md).
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from cadgrasp.formats import save_grasps, save_scene
from cadgrasp.sim_eval import EvalConfig, evaluate_grasps
from cadgrasp.structures import PrimitiveAsset, Scene, SceneObject
from cadgrasp.synthesis.box_grasps import design_top_grasp


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--count", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--iters", type=int, default=800)
    a = ap.parse_args()
    out = Path(a.out)
    rng = np.random.default_rng(a.seed)
    kept = tried = 0
    while kept < a.count and tried < 4 * a.count:
        tried += 1
        half = (rng.uniform(0.015, 0.03), rng.uniform(0.015, 0.035), rng.uniform(0.035, 0.07))
        yaw = rng.uniform(-np.pi, np.pi)
        pos = np.r_[rng.uniform(-0.1, 0.1, 2), half[2]]
        box = SceneObject(
            "box",
            PrimitiveAsset("box", tuple(round(h, 4) for h in half)),
            pos,
            np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]),
        )
        name = f"oracle_{kept:03d}"
        scene = Scene([box], name=name)
        g = design_top_grasp("leap", box, depth=float(rng.uniform(0.015, 0.03)), iters=a.iters, seed=tried)
        ok = all(evaluate_grasps(scene, g, EvalConfig(mode=m)).records[0].success for m in ("protocol", "strict"))
        print(
            f"try {tried}: box {np.round(np.array(half) * 200, 1)} cm, yaw {np.degrees(yaw):.0f} deg -> "
            f"{'kept' if ok else 'rejected (simulation)'}",
            file=sys.stderr,
        )
        if ok:
            save_scene(scene, out / f"{name}.json")
            save_grasps(g, out / "grasps" / f"{name}.npz")
            kept += 1
    print(f"{kept} validated grasps in {out} ({tried} designed)")


if __name__ == "__main__":
    main()
