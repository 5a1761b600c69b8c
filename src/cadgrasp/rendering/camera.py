"""Pinhole camera model and view sampling.

Camera frame: OpenCV convention, x right, y down, z forward (the optical axis). ``T_table_camera``
maps camera coordinates to the table frame. (MuJoCo cameras look along -z with y up; the renderer
converts.) Pixel (u, v) has its centre at integer coordinates, u along the width.
"""

from dataclasses import dataclass

import numpy as np

from cadgrasp.errors import ConfigError


@dataclass(frozen=True)
class CameraIntrinsics:
    """Defaults are like an Intel RealSense D415/D435 colour stream at 640x480 (fx = fy = 607 px,
    about 55 x 43 degrees field of view)."""

    width: int = 640
    height: int = 480
    fx: float = 607.0
    fy: float = 607.0
    cx: float = 319.5
    cy: float = 239.5

    def __post_init__(self) -> None:
        for k in ("width", "height"):
            if getattr(self, k) < 1:
                raise ConfigError("CameraIntrinsics", k, getattr(self, k), "must be >= 1 [px]")
        for k in ("fx", "fy"):
            if not getattr(self, k) > 0:
                raise ConfigError("CameraIntrinsics", k, getattr(self, k), "must be a positive focal length [px]")

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def resized(self, width: int, height: int) -> "CameraIntrinsics":
        """The same camera at another resolution (focal lengths and principal point scaled)."""
        sx, sy = width / self.width, height / self.height
        return CameraIntrinsics(
            width, height, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5
        )

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 3) unnormalized ray directions (x, y, 1) in the camera frame."""
        u, v = np.meshgrid(np.arange(self.width), np.arange(self.height))
        return np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones(u.shape)], -1)


def look_at(eye: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_table_camera`` of a camera at ``eye`` looking at ``target`` (OpenCV axes, image 'up' ~ ``up``)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    f = target - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, np.asarray(up, float))
    if np.linalg.norm(r) < 1e-8:  # looking straight along 'up': pick any right vector
        r = np.cross(f, [0.0, 1.0, 0.0])
    r /= np.linalg.norm(r)
    dn = np.cross(f, r)
    T = np.eye(4)
    T[:3, :3] = np.stack([r, dn, f], 1)
    T[:3, 3] = eye
    return T


@dataclass(frozen=True)
class ViewSamplerConfig:
    """Views on a hemisphere around the workspace, looking at it (the original renders 256 per scene)."""

    distance_m: tuple[float, float] = (0.55, 0.85)
    """Camera distance from the look-at point [m]."""
    elevation_deg: tuple[float, float] = (35.0, 80.0)
    """Angle above the table plane [deg]."""
    target_jitter_m: float = 0.03
    """The look-at point is the workspace centre plus uniform jitter in [-j, j]^2 [m]."""
    roll_deg: tuple[float, float] = (0.0, 0.0)
    """Rotation of the camera about its optical axis [deg], uniform in this range (a camera on a robot's wrist or
    mounted sideways); (0, 0): image 'up' points up the table's normal, and no roll is drawn (the poses of earlier
    views are unchanged)."""


RANDOMIZED_VIEWS = ViewSamplerConfig(distance_m=(0.45, 0.95), elevation_deg=(20.0, 90.0), roll_deg=(0.0, 360.0))
"""Views for domain randomization: any roll, from 20 deg above the table to straight down."""


def sample_views(
    n: int, seed: int, centre: tuple[float, float, float] = (0.0, 0.0, 0.0), config: ViewSamplerConfig | None = None
) -> np.ndarray:
    """(n, 4, 4) camera poses ``T_table_camera``; azimuths uniform, deterministic in ``seed``."""
    cfg = config or ViewSamplerConfig()
    rng = np.random.default_rng(seed)
    out = np.zeros((n, 4, 4))
    for i in range(n):
        dist = rng.uniform(*cfg.distance_m)
        el = np.deg2rad(rng.uniform(*cfg.elevation_deg))
        az = rng.uniform(0, 2 * np.pi)
        target = np.asarray(centre, float) + np.r_[rng.uniform(-cfg.target_jitter_m, cfg.target_jitter_m, 2), 0.0]
        eye = target + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        out[i] = look_at(eye, target)
        if cfg.roll_deg != (0.0, 0.0):
            a = np.deg2rad(rng.uniform(*cfg.roll_deg))
            c, s = np.cos(a), np.sin(a)
            out[i, :3, :3] = out[i, :3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return out
