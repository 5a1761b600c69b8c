"""A user's depth image or point cloud -> an ``Observation`` (table frame, camera pose, pixel grid).

Depth image: every pixel with a measurement (inside the mask, when one is given, and nearer than
``max_depth_m``) is back-projected through K (:func:`cadgrasp.rendering.backproject`, the renderer's own
model), so ``pixel_index`` is the pixel it came from.

Point cloud: the scene network works on a range image, so a cloud without a pixel grid is given one: its
camera-frame points are projected through K (the caller's, else the project's default rendering camera,
:class:`cadgrasp.rendering.CameraIntrinsics`, 640 x 480) and rounded to the nearest pixel; where several
points fall on one pixel the nearest to the camera is kept and the others are dropped (counted as
``occluded``), as are points behind the camera or outside the image (``outside_image``). ``view`` then holds
the depth image made of the kept points. A table-frame cloud without a camera pose is seen by a virtual
camera: 60 deg above the table on its -y side, looking at the centroid of the points, moved back until every
point is in the image (the pose is reported in ``T_table_camera``).

Both: the table plane is taken from ``T_table_camera`` when given, else fitted
(:func:`cadgrasp.camera.fit_table_plane`); then points more than ``below_table_m`` under the table
(``below_table``) or farther than ``radius_m`` from the table origin along the table (``too_far``) are
dropped, and every drop is counted in :attr:`CameraInput.counts`. ``max_depth_m`` (camera z) is not applied to the
virtual camera, whose depth says nothing about the sensor.
"""

from dataclasses import dataclass, field

import numpy as np

from cadgrasp.camera.plane import PlaneFitConfig, TablePlane, fit_table_plane, given_table_plane
from cadgrasp.camera.spec import CameraSpec, check_intrinsics, check_pose
from cadgrasp.errors import ConfigError, InputError
from cadgrasp.geometry.transforms import invert_transform
from cadgrasp.rendering.camera import CameraIntrinsics, look_at
from cadgrasp.rendering.pointcloud import backproject, to_table
from cadgrasp.structures import DepthView, Observation
from cadgrasp.units import MAX_CAMERA_DISTANCE_M, millimetres_message

MAX_CLOUD_MEDIAN_M = MAX_CAMERA_DISTANCE_M
"""A cloud whose median distance from its frame origin exceeds this is taken as millimetres."""


@dataclass(frozen=True)
class WorkspaceConfig:
    """Which measured points count as the scene on the table."""

    below_table_m: float = 0.01
    """Points lower than this under the table plane are dropped (sensor noise, the floor) [m]."""
    max_depth_m: float = 3.0
    """Points farther than this along the optical axis are dropped before the plane fit (far walls, floor) [m]."""
    radius_m: float = 1.0
    """Points farther than this from the table origin, measured along the table, are dropped [m]."""
    virtual_elevation_deg: float = 60.0
    """Elevation of the virtual camera of a table-frame cloud that comes without a camera pose [deg]."""

    def __post_init__(self) -> None:
        if not self.below_table_m >= 0:
            raise ConfigError("WorkspaceConfig", "below_table_m", self.below_table_m, "must be >= 0 [m]")
        for name in ("max_depth_m", "radius_m"):
            if not getattr(self, name) > 0:
                raise ConfigError("WorkspaceConfig", name, getattr(self, name), "must be > 0 [m]")
        if not 10 <= self.virtual_elevation_deg <= 90:
            raise ConfigError(
                "WorkspaceConfig", "virtual_elevation_deg", self.virtual_elevation_deg, "must be in [10, 90] [deg]"
            )


@dataclass
class CameraInput:
    """What ``cadgrasp predict`` runs on, with the provenance of every dropped point."""

    observation: Observation
    """Table-frame points (N, 3) float32 [m] with ``T_table_camera``, ``pixel_index`` and ``image_hw`` (of
    ``view``)."""
    view: DepthView | None
    """The depth image the points index: the user's (``backend='camera'``) or the cloud's projection
    (``backend='cloud'``)."""
    table: TablePlane
    color: np.ndarray | None = None
    """(H, W, 3) uint8 colour image of the view (pictures only), or None."""
    counts: dict[str, int] = field(default_factory=dict)
    """``input`` (pixels or points given), ``kept``, and each reason for dropping (``no_depth``, ``masked``,
    ``non_finite``, ``below_table``, ``too_far``, ``outside_image``, ``occluded``)."""

    @property
    def image_hw(self) -> tuple[int, int]:
        """(H, W) [px] of the pixel grid ``pixel_index`` refers to."""
        return (self.view.height, self.view.width)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics [px] of the pixel grid."""
        return self.view.K

    def summary(self) -> dict:
        """JSON-ready report: the table, the image grid and the point counts."""
        return {
            "source": self.observation.source,
            "image_hw": list(self.image_hw),
            "K": np.round(self.K, 4).tolist(),
            "table": self.table.summary(),
            "counts": dict(self.counts),
        }


def _table(points_camera: np.ndarray, T_table_camera: np.ndarray | None, plane: PlaneFitConfig | None) -> TablePlane:
    if T_table_camera is not None:
        return given_table_plane(points_camera, T_table_camera, plane)
    return fit_table_plane(points_camera, plane)


def _crop(points_table: np.ndarray, ws: WorkspaceConfig, counts: dict) -> np.ndarray:
    """Keep mask (N,) of table-frame points on or above the table within ``radius_m`` of the table origin."""
    below = points_table[:, 2] < -ws.below_table_m
    far = ~below & (np.linalg.norm(points_table[:, :2], axis=1) > ws.radius_m)
    counts["below_table"] = int(below.sum())
    counts["too_far"] = counts.get("too_far", 0) + int(far.sum())
    return ~(below | far)


def _nothing_left(counts: dict, fix: str) -> InputError:
    drops = ", ".join(f"{k} {v}" for k, v in counts.items() if k not in ("input", "kept") and v)
    return InputError(f"no point is left on the table after cropping ({drops}); {fix}")


def observation_from_depth(
    depth: np.ndarray,
    camera: CameraSpec,
    mask: np.ndarray | None = None,
    plane: PlaneFitConfig | None = None,
    workspace: WorkspaceConfig | None = None,
    color: np.ndarray | None = None,
    source: str = "camera",
) -> CameraInput:
    """A depth image (H, W) [m] (0 = no measurement) of ``camera`` -> :class:`CameraInput` (module docstring)."""
    ws = workspace or WorkspaceConfig()
    d = np.asarray(depth)
    if d.ndim != 2 or min(d.shape, default=0) < 1:
        raise InputError(f"depth must be one (H, W) image [m], got shape {d.shape}")
    H, W = d.shape
    cam = camera.with_size(W, H)
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)
    valid = d > 0
    counts = {"input": H * W, "no_depth": int((~valid).sum())}
    if not valid.any():
        raise InputError("the depth image has no valid pixel (all 0, NaN or inf); pass the depth stream's frame")
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != d.shape:
            raise InputError(
                f"the mask is {mask.shape[1] if mask.ndim > 1 else '?'}x{mask.shape[0]} px but the depth image is "
                f"{W}x{H} px; save the mask at the depth image's resolution"
            )
        counts["masked"] = int((valid & ~mask).sum())
        valid &= mask
    far = valid & (d > ws.max_depth_m)
    counts["too_far"] = int(far.sum())
    valid &= ~far
    if not valid.any():
        raise _nothing_left(counts, "widen the mask or raise WorkspaceConfig.max_depth_m")
    kept_depth = np.where(valid, d, 0.0).astype(np.float32)
    probe = DepthView(kept_depth, cam.K, np.eye(4))
    pc, idx = backproject(probe)  # (M, 3) camera frame, (M,) flat pixel index
    table = _table(pc, cam.T_table_camera, plane)
    pt = to_table(pc, table.T_table_camera)
    keep = _crop(pt, ws, counts)
    if not keep.any():
        raise _nothing_left(counts, "check T_table_camera (table top z = 0, z up) or pass a mask of the table")
    counts["kept"] = int(keep.sum())
    if color is not None:
        color = np.asarray(color)
        if color.shape != (H, W, 3):
            raise InputError(
                f"the colour image has shape {color.shape} but the depth image is (H, W) = ({H}, {W}); pass a "
                "colour image registered to (aligned with) the depth image"
            )
        color = color.astype(np.uint8)
    final_depth = np.zeros_like(kept_depth)
    final_depth.reshape(-1)[idx[keep]] = kept_depth.reshape(-1)[idx[keep]]
    view = DepthView(final_depth, cam.K.copy(), table.T_table_camera.copy(), None, source, 0, "camera")
    obs = Observation(
        points_table=pt[keep].astype(np.float32),
        T_table_camera=table.T_table_camera.copy(),
        labels=None,
        source=source,
        pixel_index=idx[keep].astype(np.int64),
        image_hw=(int(H), int(W)),
    )
    return CameraInput(obs, view, table, color, counts)


def _virtual_camera(points_table: np.ndarray, intr: CameraIntrinsics, elevation_deg: float) -> np.ndarray:
    """``T_table_camera`` of a camera on the table's -y side that sees every point (module docstring)."""
    target = points_table.mean(0)
    target[2] = max(float(target[2]), 0.0)
    el = np.deg2rad(elevation_deg)
    direction = np.array([0.0, -np.cos(el), np.sin(el)])
    dist = 0.7
    for _ in range(40):
        T = look_at(target + dist * direction, target)  # straight down: look_at picks the image axes
        pc = to_table(points_table, invert_transform(T))
        z = pc[:, 2]
        if np.all(z > 0.05):
            u = intr.fx * pc[:, 0] / z + intr.cx
            v = intr.fy * pc[:, 1] / z + intr.cy
            if np.all((u > -0.5) & (u < intr.width - 0.5) & (v > -0.5) & (v < intr.height - 0.5)):
                return T
        dist *= 1.15
    return T


def observation_from_cloud(
    points: np.ndarray,
    frame: str = "camera",
    T_table_camera: np.ndarray | None = None,
    K: np.ndarray | None = None,
    image_size: tuple[int, int] | None = None,
    plane: PlaneFitConfig | None = None,
    workspace: WorkspaceConfig | None = None,
    source: str = "cloud",
) -> CameraInput:
    """A point cloud (N, 3) [m] in the ``camera`` or ``table`` frame -> :class:`CameraInput` (module docstring).

    ``image_size`` is (width, height) [px]; without it, K's principal point is taken as the image centre.
    A camera-frame cloud without ``T_table_camera`` gets a fitted table; a table-frame cloud without it gets
    the virtual camera.
    """
    ws = workspace or WorkspaceConfig()
    if frame not in ("camera", "table"):
        raise InputError(f"frame = {frame!r}: the cloud's frame must be 'camera' or 'table'")
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3 or p.dtype.kind not in "fiu":
        raise InputError(f"the point cloud must be an (N, 3) array of numbers [m], got shape {p.shape}")
    if len(p) == 0:
        raise InputError("the point cloud is empty (0 points); export the cloud again")
    p = p.astype(np.float64)
    finite = np.all(np.isfinite(p), axis=1)
    counts = {"input": len(p), "non_finite": int((~finite).sum())}
    if not finite.any():
        raise InputError(f"all {len(p)} points of the cloud are NaN or infinite; export the valid points")
    p = p[finite]
    med = float(np.median(np.linalg.norm(p - (0 if frame == "camera" else np.median(p, 0)), axis=1)))
    if med > MAX_CLOUD_MEDIAN_M:
        what = f"the cloud's median distance, {med:.0f} units,"
        raise InputError(millimetres_message("point cloud", what, "divide the points by 1000"))
    if K is None:
        intr = CameraIntrinsics()
        if image_size is not None:
            intr = intr.resized(*image_size)
    else:
        Kc = check_intrinsics(K, "K")
        w, h = image_size or (int(round(2 * Kc[0, 2] + 1)), int(round(2 * Kc[1, 2] + 1)))
        if w < 1 or h < 1:
            raise InputError(f"image size {w}x{h} px from K's principal point is invalid; pass image_size (W, H)")
        intr = CameraIntrinsics(int(w), int(h), Kc[0, 0], Kc[1, 1], Kc[0, 2], Kc[1, 2])
    T = None if T_table_camera is None else check_pose(T_table_camera, "T_table_camera")
    virtual = frame == "table" and T is None
    if frame == "table":
        if virtual:
            T = _virtual_camera(p, intr, ws.virtual_elevation_deg)
        pc = to_table(p, invert_transform(T))
    else:
        pc = p
    far = (pc[:, 2] > ws.max_depth_m) & (not virtual)  # a virtual camera's depth says nothing about the sensor
    counts["too_far"] = int(far.sum())
    pc = pc[~far]
    if len(pc) == 0:
        raise _nothing_left(counts, "raise WorkspaceConfig.max_depth_m or check the cloud's frame")
    table = _table(pc, T, plane)
    pt = to_table(pc, table.T_table_camera)
    keep = _crop(pt, ws, counts)
    pc, pt = pc[keep], pt[keep]
    # pixel grid: nearest point per pixel
    z = pc[:, 2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    u = np.round(intr.fx * pc[:, 0] / zs + intr.cx).astype(np.int64)
    v = np.round(intr.fy * pc[:, 1] / zs + intr.cy).astype(np.int64)
    inside = front & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    counts["outside_image"] = int((~inside).sum())
    cand = np.flatnonzero(inside)
    flat = v[cand] * intr.width + u[cand]
    order = np.lexsort((z[cand], flat))  # by pixel, then nearest first
    first = np.ones(len(order), dtype=bool)
    first[1:] = flat[order][1:] != flat[order][:-1]
    chosen = np.sort(cand[order[first]])
    counts["occluded"] = int(len(cand) - len(chosen))
    if len(chosen) == 0:
        raise _nothing_left(counts, "check the cloud's frame and T_table_camera, or pass K and image_size")
    counts["kept"] = int(len(chosen))
    pix = v[chosen] * intr.width + u[chosen]
    depth = np.zeros((intr.height, intr.width), dtype=np.float32)
    depth.reshape(-1)[pix] = z[chosen]
    view = DepthView(depth, intr.K, table.T_table_camera.copy(), None, source, 0, "cloud")
    obs = Observation(
        points_table=pt[chosen].astype(np.float32),
        T_table_camera=table.T_table_camera.copy(),
        labels=None,
        source=source,
        pixel_index=pix.astype(np.int64),
        image_hw=(int(intr.height), int(intr.width)),
    )
    return CameraInput(obs, view, table, None, counts)
