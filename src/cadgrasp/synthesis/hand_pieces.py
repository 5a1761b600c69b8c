"""The hand's collision geometry as convex pieces in link frames, for scene-points-in-hand penetration.

MuJoCo collides every hand geom as a convex shape (boxes, capsules, and meshes as their convex hulls), so
the exact penetration of an object point into the hand is max(0, -min_g sdf_g). Sampling the hand's
surface alone misses object corners and edges that poke between hand samples; this is the other
direction (DexGraspNet's E_pen takes object points inside the hand).
"""

from dataclasses import dataclass

import mujoco
import numpy as np
import torch
from jaxtyping import Float
from torch import Tensor

from cadgrasp.geometry.rotations import quat_to_matrix
from cadgrasp.geometry.sampling import farthest_point_sampling
from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.kinematics.point_sets import HandPointSets
from cadgrasp.synthesis.scene_sdf import (
    SEARCH_EPS_M,
    NearPairs,
    convex_piece,
    grouped_sdf,
    hull_feature_points,
    pad_planes,
    polytope_vertices,
)


@dataclass
class HandPieces:
    link: Tensor  # (G,) long link index of each collision geom
    rotation: Tensor  # (G, 3, 3) geom frame in its link frame
    position: Tensor  # (G, 3) [m]
    kind: Tensor  # (G,) long
    planes: Tensor  # (G, K, 4) geom-frame planes (polytopes)
    size: Tensor  # (G, 3) MuJoCo size [m]
    bound_radius: Tensor  # (G,) [m]


def collision_geoms(hand: HandModel) -> list[tuple[int, int]]:
    """(geom id, link index) of every collision geom of the hand."""
    m = hand.mj_model
    body_to_link = {lk.body_id: i for i, lk in enumerate(hand.links)}
    return [
        (g, body_to_link[int(m.geom_bodyid[g])])
        for g in range(m.ngeom)
        if int(m.geom_bodyid[g]) in body_to_link and (m.geom_contype[g] or m.geom_conaffinity[g])
    ]


def build_hand_pieces(hand: HandModel) -> HandPieces:
    m = hand.mj_model
    rows = []
    for g, link in collision_geoms(hand):
        kind, radius, planes = convex_piece(m, g)
        R = quat_to_matrix(m.geom_quat[g])
        rows.append((link, R, m.geom_pos[g].copy(), kind, planes, m.geom_size[g].copy(), radius))
    link, R, p, kind, planes, size, radius = zip(*rows)
    kw = dict(device=hand.device, dtype=hand.dtype)
    return HandPieces(
        link=torch.tensor(link, device=hand.device),
        rotation=torch.tensor(np.array(R), **kw),
        position=torch.tensor(np.array(p), **kw),
        kind=torch.tensor(kind, device=hand.device),
        planes=torch.tensor(pad_planes(list(planes)), **kw),
        size=torch.tensor(np.array(size), **kw),
        bound_radius=torch.tensor(radius, **kw),
    )


class StaticPoints:
    """Fixed world points (P, 3) [m] with a KD-tree, so each hand piece finds its neighbours in C."""

    def __init__(self, points: np.ndarray, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32):
        from scipy.spatial import cKDTree

        self.tree = cKDTree(points)
        self.points = torch.as_tensor(points, dtype=dtype, device=device)

    def pairs(self, centres: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(query index, point index) of every point within radii[q] of centres[q]."""
        hits = self.tree.query_ball_point(centres, radii)
        counts = np.fromiter((len(h) for h in hits), int, len(hits))
        if counts.sum() == 0:
            return np.zeros(0, int), np.zeros(0, int)
        return np.repeat(np.arange(len(hits)), counts), np.concatenate([np.asarray(h, int) for h in hits if h])


def points_in_hand(
    pieces: HandPieces,
    link_poses: Float[Tensor, "B L 4 4"],
    points: StaticPoints,
    margin_m: float = 0.0,
    near: NearPairs | None = None,
) -> Float[Tensor, "B P"]:
    """Penetration depth [m] (>= 0) of fixed world points into the hand of each particle grown by
    ``margin_m``, summed over the hand's convex pieces; a piece counts for the points within its bounding sphere
    grown by the margin. ``near`` reuses an earlier call's candidate pairs (:class:`NearPairs`; the same depths)."""
    T = link_poses[:, pieces.link]  # (B, G, 4, 4)
    R = T[..., :3, :3] @ pieces.rotation  # (B, G, 3, 3) geom frames in the world
    c = (T[..., :3, :3] @ pieces.position.unsqueeze(-1)).squeeze(-1) + T[..., :3, 3]  # (B, G, 3)
    B, G = c.shape[:2]
    P = points.points.shape[0]
    flat = torch.zeros(B * P, dtype=c.dtype, device=c.device)
    with torch.no_grad():
        centres = c.detach().reshape(-1, 3)
        r = (pieces.bound_radius + margin_m).repeat(B)  # (B G,)

        def search(slack: float) -> tuple[Tensor, Tensor]:
            grown = (r + max(slack, SEARCH_EPS_M)).cpu().numpy()
            q, i = points.pairs(centres.cpu().numpy(), grown)
            return torch.as_tensor(q, device=c.device), torch.as_tensor(i, device=c.device)

        q, i = search(0.0) if near is None else near.candidates(centres, search)
        # every pair decided by one elementwise test, so a full and a reused search keep the same pairs
        keep = ((points.points[i] - centres[q]).square().sum(1) < r[q].square()).nonzero(as_tuple=True)[0]
        q, i = q[keep], i[keep]
    if len(q) == 0:
        return flat.reshape(B, P)
    b, g = q // G, q % G
    local = (R[b, g].transpose(1, 2) @ (points.points[i] - c[b, g]).unsqueeze(-1)).squeeze(-1)
    d = torch.relu(margin_m - grouped_sdf(pieces.kind, pieces.planes, pieces.size, g, local))
    return flat.index_add(0, b * P + i, d).reshape(B, P)


def push_to_hulls(hand: HandModel, points: np.ndarray, normals: np.ndarray, geoms: np.ndarray) -> np.ndarray:
    """Move link-frame surface samples of mesh geoms (N, 3) outward along their normals onto the geom's
    convex hull, which is what MuJoCo collides (a non-convex mesh's hull sticks out of its surface)."""
    m = hand.mj_model
    out = points.copy()
    for g in np.unique(geoms):
        if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        rows = np.flatnonzero(geoms == g)
        _, _, planes = convex_piece(m, int(g))
        R, p0 = quat_to_matrix(m.geom_quat[g]), m.geom_pos[g]
        p, n = (points[rows] - p0) @ R, normals[rows] @ R  # to the geom frame
        slack = planes[:, 3][None] - p @ planes[:, :3].T  # (n, K) >= 0 inside
        rate = n @ planes[:, :3].T
        t = np.where(rate > 1e-9, slack / np.where(rate > 1e-9, rate, 1.0), np.inf).min(1)
        out[rows] = (p + np.clip(t, 0, 0.05)[:, None] * n) @ R.T + p0
    return out


def hand_collision_points(
    hand: HandModel, point_sets: HandPointSets, n_surface: int, feature_spacing_m: float, tip_spacing_m: float
) -> tuple[Tensor, Tensor]:
    """Link-frame points (N, 3) and their link (N,) covering what MuJoCo collides: surface samples moved
    onto the hulls of mesh geoms (every sample of the fingertip links, an FPS subset of ``n_surface``
    elsewhere), plus the vertices and crease edges of every geom's convex piece (every
    ``tip_spacing_m`` on the fingertip links, which touch the objects, ``feature_spacing_m`` elsewhere)."""
    m = hand.mj_model
    ps = point_sets
    pts = push_to_hulls(hand, ps.surface_points.cpu().numpy(), ps.surface_normals.cpu().numpy(), ps.surface_geom)
    link = ps.surface_link.cpu().numpy()
    tip_links = [hand.link_index(t.body) for t in hand.spec.fingertips]
    tips = np.isin(link, tip_links)
    rest = np.flatnonzero(~tips)
    pick = rest[farthest_point_sampling(torch.as_tensor(pts[rest], dtype=torch.float32), n_surface).numpy()]
    P, L = [pts[tips], pts[pick]], [link[tips], link[pick]]
    for g, li in collision_geoms(hand):
        v = polytope_vertices(m, g)
        if v is None:
            continue  # capsules and spheres have no creases; their surface samples cover them
        spacing = tip_spacing_m if li in tip_links else feature_spacing_m
        f = hull_feature_points(v, spacing) @ quat_to_matrix(m.geom_quat[g]).T + m.geom_pos[g]
        P.append(f)
        L.append(np.full(len(f), li))
    kw = dict(device=hand.device)
    return torch.tensor(np.concatenate(P), dtype=hand.dtype, **kw), torch.tensor(np.concatenate(L), **kw)
