"""Physical sanity of a settled scene: every object supported, none below the table, no deep overlaps."""

import mujoco
import numpy as np

from cadgrasp.scenes.mjcf_scene import add_objects, add_table, object_bodies
from cadgrasp.structures import Scene


def scene_report(scene: Scene, margin_m: float = 0.002) -> list[dict]:
    """Per object: lowest signed distance to the table [m], deepest penetration into anything [m]
    (negative contact distance), and what supports it (contacts closer than ``margin_m``)."""
    mjs = mujoco.MjSpec()
    add_table(mjs, scene, 1, 1, [0.005, 1.0])
    add_objects(mjs, scene, 1, 1, [0.005, 1.0])
    for g in mjs.geoms:
        g.margin = margin_m
    m = mjs.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    bodies = object_bodies(m, scene)
    table = m.geom("table").id
    body_of_geom = m.geom_bodyid
    names = {int(b): o.name for b, o in zip(bodies, scene.objects)}
    report = []
    for b, o in zip(bodies, scene.objects):
        geoms = np.flatnonzero(body_of_geom == b)
        to_table = min(mujoco.mj_geomDistance(m, d, int(g), table, 1.0, None) for g in geoms)
        supports, deepest = set(), 0.0
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom[0]), int(c.geom[1])
            b1, b2 = body_of_geom[g1], body_of_geom[g2]
            if b not in (b1, b2) or b1 == b2:
                continue
            other = b2 if b1 == b else b1
            supports.add("table" if other == 0 else names.get(int(other), "?"))
            deepest = min(deepest, float(c.dist))
        report.append(
            {
                "name": o.name,
                "table_distance_m": float(to_table),
                "penetration_m": -deepest,
                "supports": sorted(supports),
            }
        )
    return report
