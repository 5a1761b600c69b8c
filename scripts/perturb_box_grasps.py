"""Robustness of the bundled box grasps: 40 perturbed copies each (wrist +-5 mm / +-5 deg, joints +-0.05 rad),
judged in protocol and strict mode. Run: python scripts/perturb_box_grasps.py (docs/evaluator.md)."""

from collections import Counter

import numpy as np

from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.sim_eval import EvalConfig, Evaluator
from cadgrasp.structures import GraspSet
from cadgrasp.synthesis.validate import RobustnessConfig, perturb_wrists


def main(n: int = 40) -> None:
    scene = load_scene(BOX_SCENE)
    for hand in BOX_GRASPS:
        g = load_grasps(BOX_GRASPS[hand])
        rng = np.random.default_rng(0)
        T = perturb_wrists(g.T_table_wrist[0], n, rng, RobustnessConfig(translation_m=0.005, rotation_deg=5.0))
        q = np.repeat(g.q, n, 0) + rng.uniform(-0.05, 0.05, (n, g.q.shape[1]))
        copies = GraspSet(hand, g.joint_names, T, q, None, ["box"] * n)
        for mode in ("protocol", "strict"):
            recs = Evaluator(scene, hand, EvalConfig(mode=mode)).evaluate(copies).records
            failures = Counter(r.reason for r in recs if not r.success)
            print(f"{hand} {mode}: {sum(r.success for r in recs)}/{n} succeed; failures {dict(failures)}")


if __name__ == "__main__":
    main()
