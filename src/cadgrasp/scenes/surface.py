"""A scene's complete geometry as a static MuJoCo model, and area-uniform samples of its surfaces."""

import mujoco
import numpy as np

from cadgrasp.kinematics.point_sets import geom_area, sample_geom_surface
from cadgrasp.scenes.mjcf_scene import add_objects, add_table
from cadgrasp.structures import Scene


def static_scene_model(scene: Scene) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The scene's table and objects at their scene poses (nothing collides), kinematics computed."""
    mjs = mujoco.MjSpec()
    add_table(mjs, scene, 0, 0, [0.02, 1.0])
    add_objects(mjs, scene, 0, 0, [0.02, 1.0])
    m = mjs.compile()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    return m, d


def sample_geoms(
    m: mujoco.MjModel, d: mujoco.MjData, geoms: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """n area-uniform points (n, 3) [m] and outward unit normals on the union of the given geoms, in the
    world (table) frame; geoms in order, so one generator gives reproducible sets."""
    if len(geoms) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    areas = np.array([geom_area(m, int(g)) for g in geoms])
    counts = rng.multinomial(n, areas / areas.sum())
    P, N = [], []
    for g, c in zip(geoms, counts):
        if c:
            p, nrm = sample_geom_surface(m, int(g), int(c), rng)
            R = d.geom_xmat[g].reshape(3, 3)
            P.append(p @ R.T + d.geom_xpos[g])
            N.append(nrm @ R.T)
    return np.concatenate(P), np.concatenate(N)
