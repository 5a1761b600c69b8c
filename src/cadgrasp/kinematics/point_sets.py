"""Point sets on a hand's collision geometry, sampled once per hand and carried by FK.

* ``surface``: area-uniform points with outward normals on every collision geom,
  ``points_per_link`` per link (split across the link's geoms by area). For penetration terms.
* ``palmar``: the subset of surface points on the grasping side of each link: normal
  within ``palmar_angle_deg`` of the link's palmar axis. The palmar axis of a finger link
  is its fingertip's inward normal carried to that link at the zero pose (fingers straight);
  for palm links it is palm -z. For contact terms.
* ``keypoints``: spheres for self-penetration: the centres of the (up to) two largest
  collision geoms of each link, radius = the geom's smallest half-extent.

Everything is in link frames; use :func:`transform_link_points` to get world points.
Sampling is deterministic for a given seed.
"""

from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.geometry.rotations import quat_to_matrix
from cadgrasp.kinematics.hand_model import HandModel

_G = mujoco.mjtGeom
_BOX, _CAPSULE, _SPHERE, _CYLINDER, _MESH, _ELLIPSOID = (
    int(_G.mjGEOM_BOX),
    int(_G.mjGEOM_CAPSULE),
    int(_G.mjGEOM_SPHERE),
    int(_G.mjGEOM_CYLINDER),
    int(_G.mjGEOM_MESH),
    int(_G.mjGEOM_ELLIPSOID),
)


@dataclass(frozen=True)
class PointSetConfig:
    points_per_link: int = 256
    """Surface samples per link (penetration set); 17 LEAP links -> 4352 points."""
    palmar_angle_deg: float = 50.0
    """Max angle between a point's normal and its link's palmar axis [deg]."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.points_per_link < 1:
            raise ConfigError("PointSetConfig", "points_per_link", self.points_per_link, "must be an integer >= 1")
        if not 0 < self.palmar_angle_deg <= 180:
            raise ConfigError("PointSetConfig", "palmar_angle_deg", self.palmar_angle_deg, "must be in (0, 180] [deg]")


@dataclass
class HandPointSets:
    """Point sets in link frames (tensors on the hand model's device)."""

    surface_points: torch.Tensor
    """(N, 3) [m] in the frame of link ``surface_link[i]``."""
    surface_normals: torch.Tensor
    """(N, 3) outward unit normals."""
    surface_link: torch.Tensor
    """(N,) long link index."""
    surface_geom: np.ndarray
    """(N,) MuJoCo geom id each point was sampled on (for tests and debugging)."""
    palmar_mask: torch.Tensor
    """(N,) bool: point belongs to the palmar (grasping-side) set."""
    keypoints: torch.Tensor
    """(K, 3) sphere centres in link frames."""
    keypoint_radius: torch.Tensor
    """(K,) [m]."""
    keypoint_link: torch.Tensor
    """(K,) long."""

    def keypoint_pairs(self, model: HandModel) -> torch.Tensor:
        """(K, K) bool: keypoint pairs on different, non-adjacent links (self-penetration is only checked
        there: a link touches itself and its parent by construction)."""
        parent = torch.tensor([lk.parent for lk in model.links], device=self.keypoint_link.device)
        a, b = self.keypoint_link[:, None], self.keypoint_link[None, :]
        return ~((a == b) | (parent[a] == b) | (parent[b] == a))

    @property
    def palmar_link(self) -> torch.Tensor:
        return self.surface_link[self.palmar_mask]


def geom_area(m: mujoco.MjModel, g: int) -> float:
    """Surface area [m^2] of a MuJoCo geom (box, capsule, sphere, cylinder, ellipsoid, mesh)."""
    t, s = int(m.geom_type[g]), m.geom_size[g]
    if t == _BOX:
        a, b, c = s
        return 8 * (a * b + b * c + a * c)
    if t == _CAPSULE:
        return 4 * np.pi * s[0] ** 2 + 4 * np.pi * s[0] * s[1]
    if t == _SPHERE:
        return 4 * np.pi * s[0] ** 2
    if t == _CYLINDER:
        return 2 * np.pi * s[0] ** 2 + 4 * np.pi * s[0] * s[1]
    if t == _MESH:
        v, f = geom_mesh(m, g)
        return float(0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum())
    if t == _ELLIPSOID:  # Knud Thomsen's approximation (relative error < 1.1 %)
        a, b, c = s**1.6075
        return float(4 * np.pi * ((a * b + a * c + b * c) / 3) ** (1 / 1.6075))
    raise InputError(
        f"geom type {t} of geom {m.geom(g).name!r} is not supported for hand point sampling; "
        "use a box, sphere, capsule, cylinder, ellipsoid or mesh geom"
    )


def geom_mesh(m: mujoco.MjModel, g: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) [m, geom frame] and faces (F, 3) of mesh geom g."""
    mid = m.geom_dataid[g]
    va, vn = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
    fa, fn = m.mesh_faceadr[mid], m.mesh_facenum[mid]
    return m.mesh_vert[va : va + vn].astype(np.float64), m.mesh_face[fa : fa + fn].astype(np.int64)


def sample_geom_surface(m: mujoco.MjModel, g: int, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:  # noqa: E501
    """n area-uniform points and outward normals on geom g, in the geom frame."""
    t, s = int(m.geom_type[g]), m.geom_size[g]
    if t == _BOX:
        half = s
        areas = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]] * 2)
        face = rng.choice(6, size=n, p=areas / areas.sum())
        axis, sign = face % 3, np.where(face < 3, 1.0, -1.0)
        p = (rng.uniform(-1, 1, (n, 3))) * half
        p[np.arange(n), axis] = sign * half[axis]
        nrm = np.zeros((n, 3))
        nrm[np.arange(n), axis] = sign
        return p, nrm
    if t in (_CAPSULE, _SPHERE, _CYLINDER):
        r = s[0]
        h = 0.0 if t == _SPHERE else s[1]
        side = 4 * np.pi * r * h
        ends = 4 * np.pi * r**2 if t != _CYLINDER else 2 * np.pi * r**2
        on_side = rng.uniform(0, side + ends, n) < side
        p = np.zeros((n, 3))
        nrm = np.zeros((n, 3))
        k = int(on_side.sum())
        phi = rng.uniform(0, 2 * np.pi, k)
        nrm[on_side] = np.stack([np.cos(phi), np.sin(phi), np.zeros(k)], 1)
        p[on_side] = r * nrm[on_side] + np.stack([np.zeros(k), np.zeros(k), rng.uniform(-h, h, k)], 1)
        k = n - k
        if t == _CYLINDER:
            rad = r * np.sqrt(rng.uniform(0, 1, k))
            phi = rng.uniform(0, 2 * np.pi, k)
            sgn = np.where(rng.uniform(size=k) < 0.5, 1.0, -1.0)
            p[~on_side] = np.stack([rad * np.cos(phi), rad * np.sin(phi), sgn * h], 1)
            nrm[~on_side] = np.stack([np.zeros(k), np.zeros(k), sgn], 1)
        else:
            u = rng.normal(size=(k, 3))
            u /= np.linalg.norm(u, axis=1, keepdims=True)
            nrm[~on_side] = u
            p[~on_side] = r * u + np.sign(u[:, 2:3]) * np.array([0, 0, h])
        return p, nrm
    if t == _MESH:
        v, f = geom_mesh(m, g)
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        cr = np.cross(b - a, c - a)
        area = 0.5 * np.linalg.norm(cr, axis=1)
        tri = rng.choice(len(f), size=n, p=area / area.sum())
        u, w = rng.uniform(size=(2, n))
        flip = u + w > 1
        u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
        p = a[tri] + u[:, None] * (b[tri] - a[tri]) + w[:, None] * (c[tri] - a[tri])
        nrm = cr[tri] / np.maximum(2 * area[tri, None], 1e-18)
        return p, nrm
    if t == _ELLIPSOID:
        # uniform directions scaled to the surface: not exactly area-uniform for elongated ellipsoids
        u = rng.normal(size=(n, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        p = u * s
        nrm = p / s**2
        return p, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    raise InputError(
        f"geom type {t} is not supported for surface sampling; use a box, sphere, capsule, cylinder, "
        "ellipsoid or mesh geom"
    )


def _to_body(m: mujoco.MjModel, g: int, p: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R = quat_to_matrix(m.geom_quat[g])
    return p @ R.T + m.geom_pos[g], n @ R.T


def _palmar_axes(model: HandModel) -> dict[int, np.ndarray]:
    """Palmar axis of each link (link frame), from fingertip normals at the zero pose."""
    spec = model.spec
    with torch.no_grad():
        q = torch.zeros(1, spec.num_joints, dtype=torch.float64)
        T = torch.eye(4, dtype=torch.float64).unsqueeze(0)
        poses = HandModel(spec, dtype=torch.float64).forward_kinematics(q, T)[0].numpy()
    axes: dict[int, np.ndarray] = {}
    palm_down_root = -spec.T_root_palm_np[:3, 2]  # palm -z in the root frame
    for name in spec.palm_links:
        i = model.link_index(name)
        axes[i] = poses[i, :3, :3].T @ palm_down_root
    for tip, chain in zip(spec.fingertips, spec.finger_chains):
        n_world = poses[model.link_index(tip.body), :3, :3] @ np.asarray(tip.normal)
        for name in chain:
            i = model.link_index(name)
            if name not in spec.palm_links:
                axes[i] = poses[i, :3, :3].T @ n_world
    return axes


def sample_hand_point_sets(model: HandModel, config: PointSetConfig | None = None) -> HandPointSets:
    """Sample the hand's point sets (see module docstring)."""
    cfg = config or PointSetConfig()
    m = model.mj_model
    rng = np.random.default_rng(cfg.seed)
    axes = _palmar_axes(model)
    cos_max = np.cos(np.deg2rad(cfg.palmar_angle_deg))
    pts, nrms, links, geoms, palmar = [], [], [], [], []
    kp, kr, kl = [], [], []
    for li, lk in enumerate(model.links):
        gids = [
            g for g in range(m.ngeom) if m.geom_bodyid[g] == lk.body_id and (m.geom_contype[g] or m.geom_conaffinity[g])
        ]
        if not gids:
            continue
        areas = np.array([geom_area(m, g) for g in gids])
        counts = rng.multinomial(cfg.points_per_link, areas / areas.sum())
        for g, c in zip(gids, counts):
            if c == 0:
                continue
            p, n = _to_body(m, g, *sample_geom_surface(m, g, int(c), rng))
            pts.append(p)
            nrms.append(n)
            links.append(np.full(len(p), li))
            geoms.append(np.full(len(p), g))
            ax = axes.get(li)
            palmar.append(n @ ax > cos_max if ax is not None else np.zeros(len(p), bool))
        vols = []
        for g in gids:
            s = m.geom_size[g]
            t = int(m.geom_type[g])
            if t == _BOX:
                vols.append((np.prod(s), float(s.min())))
            elif t in (_CAPSULE, _SPHERE, _CYLINDER):
                vols.append((s[0] ** 2 * (s[0] + s[1]), float(s[0])))
            else:  # mesh: its bounding box
                vols.append((np.prod(m.geom_size[g]), float(m.geom_size[g].min())))
        for k in np.argsort([-v for v, _ in vols])[:2]:
            kp.append(m.geom_pos[gids[k]])
            kr.append(vols[k][1])
            kl.append(li)
    dev, dt = model.device, model.dtype
    return HandPointSets(
        surface_points=torch.tensor(np.concatenate(pts), device=dev, dtype=dt),
        surface_normals=torch.tensor(np.concatenate(nrms), device=dev, dtype=dt),
        surface_link=torch.tensor(np.concatenate(links), device=dev, dtype=torch.long),
        surface_geom=np.concatenate(geoms),
        palmar_mask=torch.tensor(np.concatenate(palmar), device=dev),
        keypoints=torch.tensor(np.array(kp), device=dev, dtype=dt),
        keypoint_radius=torch.tensor(np.array(kr), device=dev, dtype=dt),
        keypoint_link=torch.tensor(np.array(kl), device=dev, dtype=torch.long),
    )
