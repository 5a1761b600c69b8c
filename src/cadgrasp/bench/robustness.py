"""The robustness figures the benchmarks report beside their headline: success in strict mode under a gentle squeeze
(``sim_eval.gentle_squeeze``), and the share of copies of a grasp with its wrist jittered that still succeed."""

import numpy as np

from cadgrasp.seeds import rng
from cadgrasp.structures import GraspSet
from cadgrasp.synthesis.validate import RobustnessConfig, perturb_wrists

JITTER = RobustnessConfig(n=4, k=0, translation_m=0.002, rotation_deg=2.0, require=False)
"""The wrist jitter: 4 copies per grasp, offsets uniform in the 2 mm ball, turned within 2 degrees about a uniform
axis through the wrist (as synthesis's robustness test)."""


def jittered(grasps: GraspSet, scene: str, config: RobustnessConfig = JITTER) -> GraspSet:
    """``config.n`` jittered copies of each grasp (N * n, in grasp order), copy stream (0, scene, grasp index,
    "jitter"): the same copies in every run."""
    n = config.n
    out = grasps.subset(np.repeat(np.arange(len(grasps)), n))
    out.T_table_wrist = np.concatenate(
        [perturb_wrists(grasps.T_table_wrist[i], n, rng(0, scene, i, "jitter"), config) for i in range(len(grasps))]
    ).reshape(-1, 4, 4)
    return out
