"""Single-view depth and segmentation rendering of a scene with MuJoCo.

Backends: ``gl`` (MuJoCo offscreen OpenGL; headless through EGL, ``MUJOCO_GL=egl``, which cadgrasp
sets by default) and ``raycast`` (``mj_multiRay``, no GL needed, ~10x slower). They give the same
depth (tested). ``auto`` uses GL when a context can be created, else ray casting.

Depth is the z coordinate in the camera frame [m] (0 where nothing is hit); segmentation is
0 for the table, k + 1 for scene object k and -1 for no hit.
"""

import warnings

import mujoco
import numpy as np

from cadgrasp.errors import CadGraspError
from cadgrasp.rendering.camera import CameraIntrinsics
from cadgrasp.rendering.fixtures import BOX, CYLINDER, FLOOR_DEPTH_M, POOL, FixtureSet
from cadgrasp.scenes.mjcf_scene import add_objects, add_table
from cadgrasp.structures import DepthView, Scene

PALETTE = np.array(
    [
        [0.90, 0.30, 0.25],
        [0.25, 0.55, 0.90],
        [0.35, 0.75, 0.35],
        [0.95, 0.70, 0.20],
        [0.60, 0.40, 0.80],
        [0.20, 0.75, 0.75],
        [0.90, 0.45, 0.70],
        [0.55, 0.55, 0.25],
        [0.40, 0.30, 0.20],
        [0.10, 0.40, 0.50],
        [0.75, 0.20, 0.45],
        [0.50, 0.80, 0.60],
    ]
)
BACKENDS = ("auto", "gl", "raycast")
_FAR = 10.0  # [m]
_SLAB_HALF_M = 4.0
"""Half-extent [m] of the table slab of a render model with fixtures."""
_PARKED_Z_M = -50.0
"""Height [m] of the fixture geoms a view does not use (under the floor, out of every view)."""


def build_render_model(scene: Scene, intr: CameraIntrinsics, fixtures: bool = False) -> mujoco.MjModel:
    """The scene's render model; with ``fixtures`` the table is a slab whose edge can be moved into view over a
    floor, and a pool of fixture geoms waits out of sight (:mod:`cadgrasp.rendering.fixtures`)."""
    mjs = mujoco.MjSpec()
    add_table(mjs, scene, 0, 0, [0.02, 1.0])
    if fixtures:
        table = mjs.geom("table")
        table.type = mujoco.mjtGeom.mjGEOM_BOX
        table.size = [_SLAB_HALF_M, _SLAB_HALF_M, 0.02]
        table.pos = [0.0, 0.0, -0.02]
        mjs.worldbody.add_geom(
            name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05], pos=[0, 0, -FLOOR_DEPTH_M]
        ).rgba = [0.35, 0.33, 0.3, 1.0]
        for kind, n in POOL.items():
            gtype = mujoco.mjtGeom.mjGEOM_BOX if kind == BOX else mujoco.mjtGeom.mjGEOM_CYLINDER
            for k in range(n):
                g = mjs.worldbody.add_geom(name=f"fixture/{kind}{k}", type=gtype, size=[0.05, 0.05, 0.05])
                g.pos = [0.0, 0.0, _PARKED_Z_M]
                g.rgba = [0.55 + 0.04 * k, 0.5, 0.45, 1.0]
    add_objects(mjs, scene, 0, 0, [0.02, 1.0])
    for i, obj in enumerate(scene.objects):
        body = mjs.body(f"object/{obj.name}")
        for g in body.geoms:
            g.rgba = [*PALETTE[i % len(PALETTE)], 1.0]
    W, H = intr.width, intr.height
    # MuJoCo intrinsics in pixel units: principal offset is measured from the image centre.
    mjs.worldbody.add_camera(
        name="view",
        resolution=[W, H],
        sensor_size=[W, H],
        focal_length=[intr.fx, intr.fy],
        principal_length=[(W - 1) / 2 - intr.cx, (H - 1) / 2 - intr.cy],
    )
    mjs.worldbody.add_light(pos=[0.3, -0.3, 1.5], dir=[-0.2, 0.2, -1.0], diffuse=[0.7, 0.7, 0.7], castshadow=False)
    mjs.visual.headlight.ambient = [0.25, 0.25, 0.25]
    mjs.visual.headlight.diffuse = [0.3, 0.3, 0.3]
    mjs.geom("table").rgba = [0.45, 0.45, 0.48, 1.0]
    mjs.stat.extent = 1.0
    mjs.visual.map.znear = 0.01
    mjs.visual.map.zfar = _FAR
    mjs.visual.quality.offsamples = 0  # no multisampling: exact per-pixel depth and labels
    mjs.visual.global_.offwidth = max(W, 640)
    mjs.visual.global_.offheight = max(H, 480)
    return mjs.compile()


class SceneRenderer:
    """Renders depth + segmentation of one scene from arbitrary camera poses."""

    def __init__(
        self, scene: Scene, intrinsics: CameraIntrinsics | None = None, backend: str = "auto", fixtures: bool = False
    ) -> None:
        """``fixtures``: the model can show structures that are not objects (:meth:`render`'s ``fixtures``)."""
        if backend not in BACKENDS:
            raise CadGraspError(f"unknown render backend {backend!r}; use one of {BACKENDS}")
        self.scene = scene
        self.intr = intrinsics or CameraIntrinsics()
        self.fixtures = fixtures
        self.model = build_render_model(scene, self.intr, fixtures)
        self._pool = (
            {kind: [self.model.geom(f"fixture/{kind}{k}").id for k in range(n)] for kind, n in POOL.items()}
            if fixtures
            else {}
        )
        """The fixture geoms of each kind (with ``fixtures``)."""
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self._geom_label = np.zeros(self.model.ngeom, dtype=np.int16)
        for i, obj in enumerate(scene.objects):
            b = self.model.body(f"object/{obj.name}").id
            self._geom_label[self.model.geom_bodyid == b] = i + 1
        self._gl = None
        if backend in ("auto", "gl"):
            try:
                self._gl = mujoco.Renderer(self.model, self.intr.height, self.intr.width)
            except Exception as exc:  # no GL context available
                if backend == "gl":
                    raise CadGraspError(
                        f"OpenGL rendering is unavailable ({exc}). Install EGL (Debian: libegl1 libegl-mesa0 "
                        "libgl1-mesa-dri), set MUJOCO_GL=egl before importing mujoco, or use --backend raycast"
                    ) from exc
                warnings.warn(f"GL rendering unavailable ({exc}); falling back to ray casting", stacklevel=2)
        self.backend = "gl" if self._gl is not None else "raycast"
        self._rays = None

    def close(self) -> None:
        if self._gl is not None:
            self._gl.close()
            self._gl = None

    def __del__(self) -> None:  # release the GL context deterministically
        try:
            self.close()
        except Exception:
            pass

    def _place_camera(self, T_table_camera: np.ndarray) -> None:
        R_mj = T_table_camera[:3, :3] * np.array([1.0, -1.0, -1.0])  # OpenCV -> MuJoCo camera axes
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, np.ascontiguousarray(R_mj).ravel())
        self.model.cam_pos[0] = T_table_camera[:3, 3]
        self.model.cam_quat[0] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def _place_fixtures(self, fixtures: FixtureSet) -> None:
        """Move the pool's geoms onto ``fixtures`` (the rest out of sight) and the table slab's edge."""
        m = self.model
        used = {BOX: 0, CYLINDER: 0}
        for ids in self._pool.values():
            m.geom_pos[ids] = [0.0, 0.0, _PARKED_Z_M]
        for f in fixtures.fixtures:
            if used[f.kind] >= POOL[f.kind]:
                raise CadGraspError(f"a view asks for more than {POOL[f.kind]} fixture {f.kind}es")
            g = self._pool[f.kind][used[f.kind]]
            used[f.kind] += 1
            size = np.array(list(f.size) + [0.0] * (3 - len(f.size)))
            m.geom_size[g] = size
            m.geom_pos[g] = f.position
            m.geom_quat[g] = [np.cos(f.yaw_rad / 2), 0.0, 0.0, np.sin(f.yaw_rad / 2)]
            half = size if f.kind == BOX else np.array([size[0], size[0], size[1]])
            m.geom_rbound[g] = float(np.linalg.norm(half))  # the ray caster's culling bounds follow the size
            m.geom_aabb[g] = np.r_[0.0, 0.0, 0.0, half]
        t = m.geom("table").id
        edge = fixtures.table_edge
        if edge is None:
            m.geom_pos[t] = [0.0, 0.0, -0.02]
            m.geom_quat[t] = [1.0, 0.0, 0.0, 0.0]
        else:  # the slab's face along the edge's direction at the edge's distance
            d = np.array([np.cos(edge.yaw_rad), np.sin(edge.yaw_rad)])
            m.geom_pos[t] = [*(d * (edge.distance_m - _SLAB_HALF_M)), -0.02]
            m.geom_quat[t] = [np.cos(edge.yaw_rad / 2), 0.0, 0.0, np.sin(edge.yaw_rad / 2)]

    def render(self, T_table_camera: np.ndarray, view_index: int = 0, fixtures: FixtureSet | None = None) -> DepthView:
        """One view; ``fixtures`` (a renderer made with ``fixtures=True``): the structures beside the objects in this
        view (none: an unbounded table, as without fixtures)."""
        T = np.asarray(T_table_camera, dtype=np.float64)
        if fixtures is not None and not self.fixtures:
            raise CadGraspError("this renderer was made without fixtures: SceneRenderer(..., fixtures=True)")
        if self.fixtures:
            self._place_fixtures(fixtures or FixtureSet())
        self._place_camera(T)
        depth, seg = self._render_gl() if self._gl is not None else self._render_rays(T)
        return DepthView(
            depth=depth,
            K=self.intr.K,
            T_table_camera=T,
            segmentation=seg,
            scene=self.scene.name,
            view_index=view_index,
            backend=self.backend,
        )

    def render_rgb(self, T_table_camera: np.ndarray) -> np.ndarray | None:
        """(H, W, 3) uint8 colour image, or None without GL."""
        if self._gl is None:
            return None
        self._place_camera(np.asarray(T_table_camera, dtype=np.float64))
        self._gl.disable_depth_rendering()
        self._gl.disable_segmentation_rendering()
        self._gl.update_scene(self.data, camera=0)
        return self._gl.render().copy()

    def _render_gl(self) -> tuple[np.ndarray, np.ndarray]:
        r = self._gl
        r.enable_depth_rendering()
        r.update_scene(self.data, camera=0)
        depth = r.render().astype(np.float32)
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        r.update_scene(self.data, camera=0)
        raw = r.render()
        r.disable_segmentation_rendering()
        geom = raw[..., 0]
        is_geom = (raw[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & (geom >= 0)
        seg = np.full(geom.shape, -1, dtype=np.int16)
        seg[is_geom] = self._geom_label[geom[is_geom]]
        miss = depth >= 0.999 * _FAR
        depth[miss] = 0.0
        seg[miss] = -1
        return depth, seg

    def _render_rays(self, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._rays is None:
            rays = self.intr.pixel_rays().reshape(-1, 3)
            self._rays = (rays / np.linalg.norm(rays, axis=1, keepdims=True), 1.0 / np.linalg.norm(rays, axis=1))
        unit, cos = self._rays
        n = len(unit)
        vec = np.ascontiguousarray(unit @ T[:3, :3].T).ravel()
        geomid = np.zeros(n, dtype=np.int32)
        dist = np.zeros(n, dtype=np.float64)
        mujoco.mj_multiRay(self.model, self.data, T[:3, 3].copy(), vec, None, 1, -1, geomid, dist, None, n, _FAR)
        hit = (dist >= 0) & (geomid >= 0)
        depth = np.where(hit, dist * cos, 0.0).astype(np.float32)
        seg = np.full(n, -1, dtype=np.int16)
        seg[hit] = self._geom_label[geomid[hit]]
        H, W = self.intr.height, self.intr.width
        return depth.reshape(H, W), seg.reshape(H, W)
