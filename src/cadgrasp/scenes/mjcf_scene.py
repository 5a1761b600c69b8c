"""Build the MuJoCo bodies of a scene (table + objects); shared by the evaluator, settling and rendering."""

import mujoco
import numpy as np

from cadgrasp.objects.parts import mesh_parts
from cadgrasp.structures import MeshAsset, PrimitiveAsset, Scene

PRIMITIVE_TYPE = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
}
OBJECT_PREFIX = "object/"


def add_table(mjs: mujoco.MjSpec, scene: Scene, contype: int, conaffinity: int, solref: list[float]) -> None:
    mjs.worldbody.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0, 0, 0.05],
        contype=contype,
        conaffinity=conaffinity,
        friction=[scene.table_friction, 0.005, 0.0001],
        solref=solref,
        rgba=[0.8, 0.8, 0.8, 1],
    )


def add_objects(mjs: mujoco.MjSpec, scene: Scene, contype: int, conaffinity: int, solref: list[float]) -> None:
    """One free body per object (name ``object/<name>``), one geom per primitive or convex part."""
    for i, obj in enumerate(scene.objects):
        body = mjs.worldbody.add_body(
            name=OBJECT_PREFIX + obj.name, pos=np.asarray(obj.position), quat=np.asarray(obj.quat_wxyz)
        )
        body.add_freejoint(name=f"{OBJECT_PREFIX}{obj.name}/free")
        common = dict(
            contype=contype,
            conaffinity=conaffinity,
            friction=[obj.friction, 0.005, 0.0001],
            density=1000.0,
            solref=solref,
        )
        if isinstance(obj.asset, PrimitiveAsset):
            size = np.zeros(3)
            size[: len(obj.asset.size)] = np.asarray(obj.asset.size) * obj.scale
            body.add_geom(type=PRIMITIVE_TYPE[obj.asset.kind], size=size, **common)
            continue
        assert isinstance(obj.asset, MeshAsset)
        for k, (V, F) in enumerate(mesh_parts(obj.asset)):
            name = f"obj{i}_part{k}"
            mjs.add_mesh(name=name, uservert=(V * obj.scale).ravel().tolist(), userface=F.ravel().tolist())
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, **common)


def object_bodies(m: mujoco.MjModel, scene: Scene) -> np.ndarray:
    return np.array([m.body(OBJECT_PREFIX + o.name).id for o in scene.objects], dtype=int)


def set_object_masses(m: mujoco.MjModel, bodies: np.ndarray, masses: np.ndarray) -> None:
    """Rescale each body's mass and inertia to the given mass [kg] (shape from uniform density)."""
    for b, mass in zip(bodies, masses):
        s = mass / m.body_mass[b]
        m.body_mass[b] *= s
        m.body_inertia[b] *= s
    mujoco.mj_setConst(m, mujoco.MjData(m))
