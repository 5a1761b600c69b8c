"""The table plane of a camera-frame cloud: RANSAC, least-squares refinement, orientation and a table frame.

Which plane is the table. Up to ``max_planes`` planes are found one after the other (RANSAC on the points the
earlier planes did not take), each refined by total least squares on its inliers in the whole cloud and turned
so that the camera (the cloud frame's origin) is on its positive side: then the objects, which stand between
the camera and the table, are above it (table z up). A wall can hold more points than the table, and both have
the rest of the scene in front of them, so "most points" or "points on the positive side" cannot tell them
apart. The rule used is the camera's own up: a camera over a table is held upright (its image top is away
from the table; the project's rendered views are made so), so the table's normal points to image-up (camera
-y) or, looking straight down, sideways in the image; a wall behind the scene, seen by a camera that looks
down at the table, has its normal pointing to image-down. Planes whose normal is more than
``up_tolerance_deg`` below the image's horizontal are therefore skipped, and of the others the one with the
most inliers is the table. A camera rolled about its optical axis (a wrist camera, a camera mounted sideways) breaks
that rule; when no plane is upright, the table is the plane that things stand on: the one with the most points just
above it (``object_band_m``, not on any plane found) over its own inliers, which a bare wall behind the scene does
not have. When neither finds a plane the fit refuses: pass ``T_table_camera`` in the camera JSON or crop the view
with a mask.

The table frame (deterministic for a given cloud and config): z is the oriented normal; x is the camera's x
axis projected on the plane (its y axis when x is nearly normal to the plane); y = z x x; the origin is the
projection of the inlier centroid onto the plane.
"""

from dataclasses import dataclass

import numpy as np

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.geometry.transforms import invert_transform

EDGE_MARGIN_M = 0.03
"""Feet closer than this to the border of a plane's inlier extent do not count as standing on it [m]."""
PLANE_FIX = "pass T_table_camera in the camera JSON, or crop the view to the table and objects with a mask"


@dataclass(frozen=True)
class PlaneFitConfig:
    """Robust table-plane fit of a camera-frame cloud."""

    iterations: int = 300
    """RANSAC hypotheses (three-point planes) per plane searched."""
    inlier_distance_m: float = 0.01
    """A point within this distance of a plane is its inlier [m] (covers RealSense noise at ~1 m)."""
    min_inlier_fraction: float = 0.1
    """A plane must hold at least this fraction of the cloud's points to count."""
    max_points: int = 20_000
    """RANSAC scores hypotheses on a random subset of this many points; the refinement uses every point."""
    max_planes: int = 3
    """Planes searched (the table, and walls or a floor that may dominate the view)."""
    up_tolerance_deg: float = 10.0
    """A table normal may point at most this far below the image's horizontal (camera +y side) [deg]."""
    object_band_m: tuple[float, float] = (0.005, 0.15)
    """Heights [m] above a plane at which points count as standing on it (the rolled-camera rule)."""
    min_object_fraction: float = 0.01
    """The rolled-camera rule needs at least this fraction of the cloud standing on the plane it picks."""
    refine_iterations: int = 3
    """Least-squares refinements (inliers recomputed after each)."""
    seed: int = 0
    """Seed of the RANSAC draws (the fit is deterministic in it)."""

    def __post_init__(self) -> None:
        for name in ("iterations", "max_points", "max_planes", "refine_iterations"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError("PlaneFitConfig", name, v, "must be an integer >= 1")
        if not self.inlier_distance_m > 0:
            raise ConfigError("PlaneFitConfig", "inlier_distance_m", self.inlier_distance_m, "must be > 0 [m]")
        if not 0 < self.min_inlier_fraction <= 1:
            raise ConfigError("PlaneFitConfig", "min_inlier_fraction", self.min_inlier_fraction, "must be in (0, 1]")
        if not 0 <= self.up_tolerance_deg <= 90:
            raise ConfigError("PlaneFitConfig", "up_tolerance_deg", self.up_tolerance_deg, "must be in [0, 90] [deg]")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError("PlaneFitConfig", "seed", self.seed, "must be an integer >= 0")


@dataclass
class TablePlane:
    """The table plane in the camera frame and the table frame built on it."""

    T_table_camera: np.ndarray
    """(4, 4) camera pose in the table frame (table top z = 0, z up, camera at z > 0)."""
    normal_camera: np.ndarray
    """(3,) unit table normal (table z axis) in the camera frame, pointing to the camera's side."""
    inlier_fraction: float
    """Fraction of the cloud within ``inlier_distance_m`` of the plane."""
    rms_m: float
    """RMS distance of the inliers to the plane [m]."""
    n_inliers: int
    source: str
    """``fitted`` (estimated from the cloud) or ``given`` (from the camera JSON / caller)."""

    @property
    def camera_height_m(self) -> float:
        """Distance of the camera above the table plane [m]."""
        return float(self.T_table_camera[2, 3])

    def summary(self) -> dict:
        """JSON-ready description (for reports)."""
        return {
            "source": self.source,
            "T_table_camera": np.round(self.T_table_camera, 6).tolist(),
            "normal_camera": np.round(self.normal_camera, 6).tolist(),
            "camera_height_m": round(self.camera_height_m, 5),
            "inlier_fraction": round(float(self.inlier_fraction), 4),
            "rms_m": round(float(self.rms_m), 6),
            "n_inliers": int(self.n_inliers),
        }


def _check_points(points_camera: np.ndarray) -> np.ndarray:
    p = np.asarray(points_camera, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"the cloud must be (N, 3) points [m], got shape {p.shape}")
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) < 3:
        raise InputError(f"the cloud has {len(p)} finite points; a table plane needs many; {PLANE_FIX}")
    return p


def _lsq_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total-least-squares plane (unit n, d) with n . p + d = 0 through ``points`` (K, 3)."""
    c = points.mean(0)
    q = points - c
    _, vecs = np.linalg.eigh(q.T @ q)  # 3x3 scatter: its least eigenvector is the normal (cheaper than an SVD)
    n = vecs[:, 0]
    return n, -float(n @ c)


def _ransac(pool: np.ndarray, cfg: PlaneFitConfig, rng: np.random.Generator) -> tuple:
    """Best three-point plane (n, d, inlier count) over the points ``pool`` (M, 3)."""
    M = len(pool)
    if M < 3:
        return None, 0.0, 0
    tri = rng.integers(0, M, size=(cfg.iterations, 3))  # (I, 3); repeated points give a zero normal, dropped below
    a, b, c = pool[tri[:, 0]], pool[tri[:, 1]], pool[tri[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    if not ok.any():
        return None, 0.0, 0
    n, a = n[ok] / norm[ok, None], a[ok]
    d = -np.einsum("ij,ij->i", n, a)
    counts = np.zeros(len(n), dtype=np.int64)
    for s in range(0, len(n), 64):  # (64, M) distance blocks keep memory small
        dist = np.abs(pool @ n[s : s + 64].T + d[s : s + 64])
        counts[s : s + 64] = (dist < cfg.inlier_distance_m).sum(0)
    best = int(np.argmax(counts))  # first maximum: deterministic
    return n[best], float(d[best]), int(counts[best])


def _refine(points: np.ndarray, n: np.ndarray, d: float, cfg: PlaneFitConfig) -> tuple[np.ndarray, float, np.ndarray]:
    inl = np.abs(points @ n + d) < cfg.inlier_distance_m
    for _ in range(cfg.refine_iterations):
        if inl.sum() < 3:
            break
        n2, d2 = _lsq_plane(points[inl])
        if n2 @ n < 0:
            n2, d2 = -n2, -d2
        n, d = n2, d2
        inl = np.abs(points @ n + d) < cfg.inlier_distance_m
    return n, d, inl


def table_frame(normal_camera: np.ndarray, d: float, centroid_camera: np.ndarray) -> np.ndarray:
    """``T_table_camera`` (4, 4) of the plane n . p + d = 0 (n unit, camera side positive, see module doc)."""
    z = np.asarray(normal_camera, float)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    if np.linalg.norm(x) < 0.1:  # camera x axis nearly normal to the table
        x = np.array([0.0, 1.0, 0.0]) - z[1] * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    origin = centroid_camera - (z @ centroid_camera + d) * z
    T_camera_table = np.eye(4)
    T_camera_table[:3, :3] = np.stack([x, y, z], 1)
    T_camera_table[:3, 3] = origin
    return invert_transform(T_camera_table)


def fit_table_plane(points_camera: np.ndarray, config: PlaneFitConfig | None = None) -> TablePlane:
    """Find the table plane of a camera-frame cloud (N, 3) [m] (rules in the module docstring)."""
    cfg = config or PlaneFitConfig()
    p = _check_points(points_camera)
    N = len(p)
    rng = np.random.default_rng(cfg.seed)
    sub = np.sort(rng.choice(N, min(N, cfg.max_points), replace=False))
    pool = p[sub]
    need = cfg.min_inlier_fraction * len(pool)
    candidates = []  # (n, d, inliers over the whole cloud)
    for _ in range(cfg.max_planes):
        n, d, count = _ransac(pool, cfg, rng)
        if n is None or count < need:
            break
        n, d, inl = _refine(p, n, d, cfg)
        if d < 0:  # camera (origin) on the positive side
            n, d = -n, -d
        candidates.append((n, d, inl))
        pool = pool[np.abs(pool @ n + d) >= cfg.inlier_distance_m]
    if not candidates:
        raise InputError(
            f"no table plane found: no plane holds {cfg.min_inlier_fraction:.0%} of the {N} points within "
            f"{cfg.inlier_distance_m * 1000:.0f} mm; {PLANE_FIX}"
        )
    min_up = -np.sin(np.deg2rad(cfg.up_tolerance_deg))
    upright = [c for c in candidates if -c[0][1] >= min_up and c[1] > cfg.inlier_distance_m]
    source = "fitted"
    if upright:
        n, d, inl = max(upright, key=lambda c: int(c[2].sum()))  # first maximum on ties: deterministic
    else:
        n, d, inl, standing = _most_stood_on(p, candidates, cfg)
        if standing < cfg.min_object_fraction * N:
            raise InputError(
                f"no table plane found: the {len(candidates)} plane(s) found face image-down (a wall?) or pass "
                f"through the camera, and none has objects standing on it; is the camera upside down? {PLANE_FIX}"
            )
        source = "fitted (rolled camera: the plane objects stand on)"
    res = p[inl] @ n + d
    return TablePlane(
        T_table_camera=table_frame(n, d, p[inl].mean(0)),
        normal_camera=n.copy(),
        inlier_fraction=float(inl.sum()) / N,
        rms_m=float(np.sqrt(np.mean(res**2))),
        n_inliers=int(inl.sum()),
        source=source,
    )


def _most_stood_on(p: np.ndarray, candidates: list, cfg: PlaneFitConfig) -> tuple[np.ndarray, float, np.ndarray, int]:
    """Of the camera-facing candidate planes, the one with the most points (on no candidate plane) at heights in
    ``object_band_m`` above it whose foot lies within its inliers' extent (the bounding box in the plane's own
    axes, less :data:`EDGE_MARGIN_M`): (n, d, inliers, that count)."""
    on_any = np.zeros(len(p), bool)
    for _, _, inl in candidates:
        on_any |= inl
    best, best_count = None, -1
    for n, d, inl in candidates:
        if d <= cfg.inlier_distance_m:
            continue  # through the camera
        a = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        uv = np.c_[p @ a, p @ b]
        # inside the inliers' extent, away from its border: another plane meeting this one at an edge (a table
        # before a wall) stands on that edge, objects stand inside
        lo, hi = uv[inl].min(0) + EDGE_MARGIN_M, uv[inl].max(0) - EDGE_MARGIN_M
        h = p @ n + d
        stand = (~on_any) & (h > cfg.object_band_m[0]) & (h < cfg.object_band_m[1])
        stand &= np.all((uv >= lo) & (uv <= hi), axis=1)
        count = int(stand.sum())
        if count > best_count:
            best, best_count = (n, d, inl), count
    if best is None:
        return candidates[0][0], candidates[0][1], candidates[0][2], 0
    return (*best, best_count)


def given_table_plane(
    points_camera: np.ndarray, T_table_camera: np.ndarray, config: PlaneFitConfig | None = None
) -> TablePlane:
    """The table plane of a known camera pose, with how well the cloud agrees with it (inliers, RMS)."""
    cfg = config or PlaneFitConfig()
    T = np.asarray(T_table_camera, dtype=np.float64)
    p = np.asarray(points_camera, dtype=np.float64).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    z = p @ T[2, :3] + T[2, 3]  # table-frame heights [m]
    inl = np.abs(z) < cfg.inlier_distance_m
    return TablePlane(
        T_table_camera=T.copy(),
        normal_camera=T[2, :3].copy(),  # the table z axis in camera coordinates: row 2 of R_table_camera
        inlier_fraction=float(inl.sum()) / max(len(p), 1),
        rms_m=float(np.sqrt(np.mean(z[inl] ** 2))) if inl.any() else float("nan"),
        n_inliers=int(inl.sum()),
        source="given",
    )
