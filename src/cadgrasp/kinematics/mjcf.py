"""Load a hand's MJCF as a collision-only MuJoCo model.

Visual meshes (``contype = conaffinity = 0``) are removed through ``MjSpec``:
compiling LEAP with its 14 MB of visual meshes takes 0.5-0.9 s, collision-only 8 ms.
"""

import functools
from pathlib import Path

import mujoco

from cadgrasp.errors import AssetError, SimulationError
from cadgrasp.kinematics.spec import HandSpec


def _is_visual(geom: mujoco.MjsGeom) -> bool:
    return geom.contype == 0 and geom.conaffinity == 0


def load_hand_spec(spec: HandSpec, keep_visual: bool = False) -> mujoco.MjSpec:
    """Parse the hand's MJCF into an editable ``MjSpec`` (collision geometry only by default)."""
    path = spec.mjcf_path()
    if not Path(path).is_file():
        raise AssetError(f"MJCF of hand {spec.name!r} not found at {path}")
    try:
        mjs = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # mujoco raises ValueError with the parser message
        raise AssetError(f"cannot parse MJCF of hand {spec.name!r} at {path}: {exc}") from exc
    if not keep_visual:
        _freeze_inertia(mjs, path)
        for geom in list(mjs.geoms):
            if _is_visual(geom):
                mjs.delete(geom)
        used = {g.meshname for g in mjs.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH}
        for mesh in list(mjs.meshes):
            if mesh.name not in used:
                mjs.delete(mesh)
    for fix in spec.mjcf_fixes:
        fix(mjs)
    return mjs


def _freeze_inertia(mjs: mujoco.MjSpec, path: Path) -> None:
    """Give every body without an ``<inertial>`` the inertia it has in the full model.

    Some MJCFs (Allegro) take body mass from visual meshes and give collision geoms
    mass 0; removing the visual geoms would then leave bodies massless.
    """
    implicit = [b for b in mjs.bodies if b.name != "world" and not b.explicitinertial]
    if not implicit:
        return
    full = mujoco.MjSpec.from_file(str(path)).compile()
    for b in implicit:
        i = mujoco.mj_name2id(full, mujoco.mjtObj.mjOBJ_BODY, b.name)
        b.explicitinertial = True
        b.mass = float(full.body_mass[i])
        b.ipos = full.body_ipos[i].copy()
        b.iquat = full.body_iquat[i].copy()
        b.inertia = full.body_inertia[i].copy()


@functools.lru_cache(maxsize=16)
def _compiled(spec: HandSpec) -> mujoco.MjModel:
    mjs = load_hand_spec(spec)
    try:
        return mjs.compile()
    except Exception as exc:
        raise SimulationError(f"MuJoCo cannot compile hand {spec.name!r}: {exc}") from exc


def load_hand_model(spec: HandSpec) -> mujoco.MjModel:
    """Compiled collision-only ``MjModel`` of the hand alone (cached; treat it as read-only)."""
    return _compiled(spec)
