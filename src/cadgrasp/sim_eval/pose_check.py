"""What the judge checks at the commanded grasp pose, before any simulation.

Two numbers, both exact MuJoCo signed distances (``mj_geomDistance``) on geometry that covers the hand's real
links (its collision geoms, each grown to contain the part of the visual mesh nearest it, ``kinematics.cover``):

* ``penetration_m``: the deepest penetration of the hand into any object or the table;
* ``self_penetration_m``: the deepest penetration between links of different fingers, or between a finger and
  the palm (links joined by a joint are left out: they meet by construction).

Strict mode fails a grasp whose penetration exceeds ``EvalConfig.grasp_penetration_max_m`` (reason
``grasp_penetration``) or whose self-penetration exceeds ``EvalConfig.self_penetration_max_m`` (``self_collision``);
protocol mode reports both and keeps the official rule.
"""

from dataclasses import dataclass

import mujoco
import numpy as np

_FAR_M = 0.01  # distances are capped here: the check is about contact and penetration, not clearance


@dataclass(frozen=True)
class PoseCheck:
    """The hand at its commanded grasp pose (joints clamped to their limits, objects at their scene poses)."""

    penetration_m: float
    """Depth of the deepest hand-scene penetration [m] (0 when nothing penetrates)."""
    penetration_with: str | None
    """The object it penetrates (``"table"`` for the table), None when nothing does."""
    self_penetration_m: float
    """Depth of the deepest penetration between links of different fingers or a finger and the palm [m]."""
    self_pair: tuple[str, str] | None
    """The two hand bodies of that penetration, None when none."""


def self_collision_pairs(m: mujoco.MjModel, geoms: np.ndarray, group_of_body: dict[int, int]) -> np.ndarray:
    """(P, 2) geom pairs of the self-collision check: geoms on bodies of different groups (a finger chain each,
    -1 for the palm: ``HandSpec.finger_index``), not joined by a joint (parent and child)."""
    pairs = []
    for i, a in enumerate(geoms):
        ba = int(m.geom_bodyid[a])
        for b in geoms[i + 1 :]:
            bb = int(m.geom_bodyid[b])
            if group_of_body[ba] == group_of_body[bb]:
                continue
            if m.body_parentid[ba] == bb or m.body_parentid[bb] == ba:
                continue
            pairs.append((int(a), int(b)))
    return np.array(pairs, dtype=int).reshape(-1, 2)


def rest_overlaps(
    m: mujoco.MjModel, pairs: np.ndarray, joint_qpos_adr: np.ndarray, rest_q: list[np.ndarray]
) -> np.ndarray:
    """(P,) bool: pairs whose two bodies have some geom pair penetrating at one of the rest poses ``rest_q`` (joint
    vectors, qpos addresses ``joint_qpos_adr``). Such an overlap is the hand model's own (Allegro's palm box
    reaches 7 mm into its thumb's proximal box at the zero pose, where the real meshes are 2 cm apart), not a
    grasp's, so the check leaves those body pairs out."""
    d = mujoco.MjData(m)
    bad_bodies: set[tuple[int, int]] = set()
    for q in rest_q:
        d.qpos[joint_qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        for a, b in pairs:
            if mujoco.mj_geomDistance(m, d, int(a), int(b), 0.001, None) < 0:
                bad_bodies.add((int(m.geom_bodyid[a]), int(m.geom_bodyid[b])))
    body = m.geom_bodyid[pairs] if len(pairs) else np.zeros((0, 2), int)
    return np.array([(int(x), int(y)) in bad_bodies for x, y in body], dtype=bool)


def deepest_pair(m: mujoco.MjModel, d: mujoco.MjData, pairs: np.ndarray, distmax: float = _FAR_M) -> tuple[float, int]:
    """Smallest signed distance [m] over geom ``pairs`` (P, 2) in the configuration of ``d`` (kinematics
    computed), capped at ``distmax``, and the index of its pair (-1 when every pair is farther)."""
    if len(pairs) == 0:
        return distmax, -1
    a, b = pairs[:, 0], pairs[:, 1]
    gap = np.linalg.norm(d.geom_xpos[a] - d.geom_xpos[b], axis=1) - m.geom_rbound[a] - m.geom_rbound[b]
    best, where = distmax, -1
    for k in np.flatnonzero(gap < distmax):
        dist = mujoco.mj_geomDistance(m, d, int(a[k]), int(b[k]), distmax, None)
        if dist < best:
            best, where = dist, int(k)
    return float(best), where


def table_distance(m: mujoco.MjModel, d: mujoco.MjData, geoms: np.ndarray, table: int) -> tuple[float, int]:
    """Smallest signed distance [m] of ``geoms`` to the table plane z = 0, capped at ``_FAR_M``, and the geom."""
    best, where = _FAR_M, -1
    for g in geoms[d.geom_xpos[geoms, 2] - m.geom_rbound[geoms] < _FAR_M]:
        dist = mujoco.mj_geomDistance(m, d, int(g), table, _FAR_M, None)
        if dist < best:
            best, where = dist, int(g)
    return float(best), where
