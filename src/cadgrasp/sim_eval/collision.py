"""Analytic pre-grasp collision check: exact signed distances between hand and scene geoms.

``mj_geomDistance`` gives the signed distance between two geoms (negative when they
penetrate); a bounding-sphere test skips pairs that are surely further than ``distmax``.
"""

import mujoco
import numpy as np

from cadgrasp.sim_eval.world import EvalWorld


def hand_scene_clearance(world: EvalWorld, data: mujoco.MjData, distmax: float = 0.01) -> float:
    """Smallest signed distance [m] between the hand and any object or the table, capped at distmax.

    ``data`` must hold the configuration to check, with kinematics computed.
    """
    m = world.model
    best = distmax
    hand = world.hand_geoms
    hp, hr = data.geom_xpos[hand], m.geom_rbound[hand]
    # table: plane z = 0, so a geom whose bounding sphere clears it by distmax cannot touch it
    for g in hand[hp[:, 2] - hr < best]:
        best = min(best, mujoco.mj_geomDistance(m, data, int(g), world.table_geom, best, None))
    scene_geoms = np.concatenate(world.object_geoms) if world.object_geoms else np.zeros(0, int)
    if len(scene_geoms) == 0:
        return float(best)
    sp, sr = data.geom_xpos[scene_geoms], m.geom_rbound[scene_geoms]
    gap = np.linalg.norm(hp[:, None] - sp[None], axis=-1) - hr[:, None] - sr[None]  # (H, S)
    for i, j in zip(*np.nonzero(gap < best)):
        best = min(best, mujoco.mj_geomDistance(m, data, int(hand[i]), int(scene_geoms[j]), best, None))
    return float(best)
