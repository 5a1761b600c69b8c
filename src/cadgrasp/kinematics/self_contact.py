"""A differentiable self-penetration energy on geometry that covers the hand's links.

Each link is a set of convex polytopes: the pieces of its cover (``kinematics.cover``: its collision geoms, each
grown to contain its part of the visual mesh), by default each piece's bounding box in its collision geom's axes,
with ``exact`` the piece's hull. A point p is inside a polytope with outward planes (n_i, d_i) when every
n_i . p + d_i <= 0, and its depth there is -max_i (n_i . p + d_i): exact inside a convex polytope. The energy sums
the depths of every link's probe points (its polytopes' vertices, face centres and, for the boxes, points along
their edges) inside the polytopes of links on other fingers or the palm (links joined by a joint, and link pairs
that overlap at the rest poses, are left out, as in the judge's check, ``sim_eval.pose_check``). Bounding spheres
first keep only the (piece, polytope) pairs that can touch, then the (point, polytope) pairs among their points: a
closed hand has its fingers side by side, but only a few dozen of its ~5,000 piece pairs within reach, so the
points of the others are never moved.
"""

from dataclasses import dataclass

import numpy as np
import torch
from jaxtyping import Float
from scipy.spatial import ConvexHull
from torch import Tensor

from cadgrasp.kinematics.cover import box_corners, cover_pieces
from cadgrasp.kinematics.hand_model import HandModel


@dataclass
class LinkPolytopes:
    """Convex pieces of every link and the points that probe them, in link frames (tensors on the model's
    device and dtype)."""

    planes: Tensor
    """(Q, F, 4) outward planes (n, d) of each polytope, padded with (0, 0, 0, -1) (never the max)."""
    centre: Tensor
    """(Q, 3) centre of each polytope's bounding sphere [m]."""
    radius: Tensor
    """(Q,) its radius [m]."""
    link: Tensor
    """(Q,) long link index of each polytope."""
    points: Tensor
    """(N, 3) probe points [m]: every polytope's vertices and face centres."""
    point_link: Tensor
    """(N,) long."""
    allowed: Tensor
    """(L, L) bool: link pairs whose penetration counts (different fingers or finger and palm, not joined)."""
    piece_count: Tensor
    """(Q,) long: each polytope's number of probe points (a polytope's points are contiguous, in polytope order)."""


def _planes_of(points: np.ndarray, probes_per_edge: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit planes (F, 4) of the hull of points (V, 3), and probe points: its vertices, face centres and,
    with ``probes_per_edge``, points along its edges (two boxes crossed like an X have no vertex inside each
    other; their edges are)."""
    h = ConvexHull(points, qhull_options="Pp")
    eq = h.equations  # n . p + d <= 0 inside, |n| = 1
    # merge coplanar facets (triangulated faces repeat their plane)
    eq = np.unique(np.round(eq, 9), axis=0)
    probes = [points[h.vertices], points[h.simplices].mean(1)]
    if probes_per_edge:
        facets: dict[tuple[int, int], list[int]] = {}  # each edge's (two) facets
        for f, tri in enumerate(h.simplices):
            for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[0], tri[2])):
                facets.setdefault((min(a, b), max(a, b)), []).append(f)
        t = np.linspace(0, 1, probes_per_edge + 2)[1:-1, None]
        for (a, b), (f0, *rest) in facets.items():
            if abs(np.dot(h.equations[f0, :3], h.equations[rest[-1] if rest else f0, :3])) > 1 - 1e-9:
                continue  # a triangulation's diagonal across a flat face, not an edge
            probes.append(points[a] + t * (points[b] - points[a]))
    return eq, np.concatenate(probes)


def link_polytopes(model: HandModel, exact: bool = False) -> LinkPolytopes:
    """The convex pieces of the cover (``kinematics.cover``: every collision geom grown to contain its part of
    the visual mesh) of every link of ``model``: each piece's bounding box in its collision geom's axes (6 planes,
    8 corners and 6 face centres: fast, a few millimetres larger than a rounded piece), or with ``exact`` the
    piece's hull itself (hundreds of planes: what the judge measures on)."""
    spec = model.spec
    by_name = {lk.name: i for i, lk in enumerate(model.links)}
    planes, centre, radius, link, probes, probe_link = [], [], [], [], [], []
    for piece in cover_pieces(spec):
        if piece.body not in by_name:
            continue
        p = piece.points() if exact else box_corners(*piece.bounding_box())
        eq, pr = _planes_of(p, 0 if exact else 5)
        c = (p.min(0) + p.max(0)) / 2
        planes.append(eq)
        centre.append(c)
        radius.append(np.linalg.norm(p - c, axis=1).max())
        link.append(by_name[piece.body])
        probes.append(pr)
        probe_link.append(np.full(len(pr), by_name[piece.body]))
    F = max(len(e) for e in planes)
    pad = np.zeros((len(planes), F, 4))
    pad[..., 3] = -1.0
    for k, e in enumerate(planes):
        pad[k, : len(e)] = e
    group = np.array([spec.finger_index(lk.name) for lk in model.links])
    parent = np.array([lk.parent for lk in model.links])
    L = len(model.links)
    ii, jj = np.meshgrid(np.arange(L), np.arange(L), indexing="ij")
    allowed = (group[ii] != group[jj]) & (parent[ii] != jj) & (parent[jj] != ii)
    kw = {"device": model.device, "dtype": model.dtype}
    polys = LinkPolytopes(
        planes=torch.tensor(pad, **kw),
        centre=torch.tensor(np.array(centre), **kw),
        radius=torch.tensor(np.array(radius), **kw),
        link=torch.tensor(np.array(link), device=model.device, dtype=torch.long),
        points=torch.tensor(np.concatenate(probes), **kw),
        point_link=torch.tensor(np.concatenate(probe_link), device=model.device, dtype=torch.long),
        allowed=torch.tensor(allowed, device=model.device),
        piece_count=torch.tensor([len(pr) for pr in probes], device=model.device, dtype=torch.long),
    )
    # link pairs that overlap at the hand's rest poses are the model's own (its collision geometry meeting at a
    # joint), not a grasp's: as the judge, leave them out (``sim_eval.pose_check.rest_overlaps``)
    q_rest = torch.stack([model.default_q()[0], torch.zeros_like(model.q_lower)]).clamp(model.q_lower, model.q_upper)
    T = torch.eye(4, **kw).expand(2, 4, 4)
    with torch.no_grad():
        _, _, n, q = self_penetration_depths(model.forward_kinematics(q_rest, T), polys)
    polys.allowed[polys.point_link[n], polys.link[q]] = False
    polys.allowed[polys.link[q], polys.point_link[n]] = False
    return polys


def self_penetration_depths(
    link_poses: Float[Tensor, "B L 4 4"], polys: LinkPolytopes, margin_m: float = 0.0
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Depths [m] of probe points inside polytopes of other fingers or the palm, grown by ``margin_m``: (depth
    (P,), batch index (P,), point index (P,), polytope index (P,)) over the (point, polytope) pairs that are
    inside (depth > 0)."""
    R, t = link_poses[..., :3, :3], link_poses[..., :3, 3]
    with torch.no_grad():  # which (point, polytope) pairs are inside, found without the graph
        Rd, td, lk = R.detach(), t.detach(), polys.link
        cen = (Rd[:, lk] @ polys.centre[..., None]).squeeze(-1) + td[:, lk]  # (B, Q, 3)
        # (piece a, polytope b) within reach: a's probe points lie within radius_a of its centre
        reach = polys.radius[:, None] + polys.radius[None, :] + margin_m
        near = (torch.cdist(cen, cen) < reach) & polys.allowed[lk][:, lk]  # (B, Q, Q)
        b, qa, q = torch.nonzero(near, as_tuple=True)
        # every probe point of each such piece a: its points are contiguous, from the running count's start
        count_all = polys.piece_count
        start = (torch.cumsum(count_all, 0) - count_all).index_select(0, qa)
        count = count_all.index_select(0, qa)
        pair = torch.repeat_interleave(torch.arange(len(b), device=b.device), count)
        first = torch.cumsum(count, 0) - count  # each pair's first row
        n = (start - first).index_select(0, pair) + torch.arange(len(pair), device=b.device)
        b, q = b.index_select(0, pair), q.index_select(0, pair)
        # rows are gathered with index_select on flattened tensors: torch's multi-index gather was 70 % of the
        # cost on the CPU
        lp = polys.point_link
        every = (Rd.index_select(1, lp) @ polys.points[..., None]).squeeze(-1) + td.index_select(1, lp)  # (B, N, 3)
        pts = _rows(every, b, n)  # (P, 3)
        keep = (pts - _rows(cen, b, q)).norm(dim=-1) < polys.radius.index_select(0, q) + margin_m
        b, n, q, pts = b[keep], n[keep], q[keep], pts[keep]
        lq = polys.link.index_select(0, q)
        depth = margin_m - _plane_max(pts, _rows(Rd, b, lq), _rows(td, b, lq), polys.planes.index_select(0, q))
        inside = depth > 0
        b, n, q = b[inside], n[inside], q[inside]
    if len(b) == 0:
        return link_poses.new_zeros(0), b, n, q
    # the depths of the points inside, differentiable in the link poses
    lq = polys.link.index_select(0, q)
    pts = _world(R, t, polys, b, n)
    return margin_m - _plane_max(pts, _rows(R, b, lq), _rows(t, b, lq), polys.planes.index_select(0, q)), b, n, q


def _rows(x: Tensor, b: Tensor, i: Tensor) -> Tensor:
    """``x[b, i]`` for x (B, L, ...) and index vectors b, i (P,) long, as one index_select on the flattened rows."""
    return x.reshape(-1, *x.shape[2:]).index_select(0, b * x.shape[1] + i)


def _world(R: Tensor, t: Tensor, polys: "LinkPolytopes", b: Tensor, n: Tensor) -> Tensor:
    """(P, 3) probe points n (P,) long of grasps b (P,) long in the world, the links at R (B, L, 3, 3), t (B, L, 3)."""
    lp = polys.point_link.index_select(0, n)
    p = polys.points.index_select(0, n)
    return (_rows(R, b, lp) @ p[..., None]).squeeze(-1) + _rows(t, b, lp)


def _plane_max(pts: Tensor, Rq: Tensor, tq: Tensor, planes: Tensor) -> Tensor:
    """(P,) max over each polytope's planes (P, F, 4) of n . p + d for points pts (P, 3) [m] in the world, the
    polytopes' links at rotations Rq (P, 3, 3) and positions tq (P, 3): minus the depth inside (negative inside)."""
    local = ((pts - tq)[:, None, :] @ Rq).squeeze(1)  # (P, 3) point in the polytope's link frame
    return ((planes[..., :3] @ local[..., None]).squeeze(-1) + planes[..., 3]).max(-1).values


def self_penetration_energy_exact(
    link_poses: Float[Tensor, "B L 4 4"], polys: LinkPolytopes, margin_m: float = 0.0
) -> Float[Tensor, " B"]:
    """Per grasp, the sum of probe-point depths [m] inside other fingers' or the palm's polytopes grown by
    ``margin_m`` (0 when the hand clears itself by the margin); differentiable in the link poses."""
    depth, b, _, _ = self_penetration_depths(link_poses, polys, margin_m)
    return link_poses.new_zeros(link_poses.shape[0]).index_add(0, b, depth)


def max_self_penetration(link_poses: Float[Tensor, "B L 4 4"], polys: LinkPolytopes) -> Float[Tensor, " B"]:
    """Per grasp, the deepest probe point [m] inside another finger's or the palm's polytope (a lower bound on
    the pair's penetration depth, exact for vertex-in-face contact)."""
    depth, b, _, _ = self_penetration_depths(link_poses, polys)
    out = link_poses.new_zeros(link_poses.shape[0])
    return out.scatter_reduce(0, b, depth, "amax", include_self=True)


def onto_cover(
    points: Tensor, normals: Tensor, link: Tensor, polytopes: LinkPolytopes, max_move_m: Tensor | None = None
) -> Tensor:
    """Surface points of the collision geometry (N, 3) [m], link frames, moved along their outward normals (N, 3) to
    the surface of their link's cover (``link_polytopes(model, exact=True)``): the farthest exit of the ray
    p + t n from the pieces of the point's link that contain p (t = 0 where none does), at most ``max_move_m`` (L,)
    [m] of the link (how far its cover grew, ``CoverPiece.grown_m``: a ray along a piece's long axis would leave it
    far away). Where the collision geometry leaves a link's visual mesh outside (a LEAP fingertip's pad by up to 3
    mm), the moved point lies on the mesh's side, as the judge measures it."""
    P = polytopes
    n_p, n_d = P.planes[..., :3], P.planes[..., 3]  # (Q, F, 3), (Q, F)
    t_out = torch.zeros(len(points), dtype=points.dtype, device=points.device)
    for q in range(len(P.link)):
        rows = torch.nonzero(link == P.link[q]).flatten()
        if not len(rows):
            continue
        p, n = points[rows], normals[rows]
        side = p @ n_p[q].T + n_d[q]  # (R, F) <= 0 inside
        inside = (side <= 1e-6).all(1)
        rate = n @ n_p[q].T  # (R, F): how fast the ray nears each plane
        exit_t = torch.where(rate > 1e-9, -side / rate.clamp_min(1e-9), torch.full_like(side, float("inf"))).amin(1)
        exit_t = torch.where(inside & torch.isfinite(exit_t), exit_t.clamp_min(0.0), torch.zeros_like(exit_t))
        t_out[rows] = torch.maximum(t_out[rows], exit_t)
    if max_move_m is not None:
        t_out = torch.minimum(t_out, max_move_m[link])
    return points + t_out[:, None] * normals


def cover_growth(model: HandModel) -> Tensor:
    """(L,) how far each link's cover grew beyond its collision geoms [m] (the largest ``CoverPiece.grown_m``)."""
    grown = torch.zeros(len(model.links), dtype=model.dtype, device=model.device)
    by_name = {lk.name: i for i, lk in enumerate(model.links)}
    for piece in cover_pieces(model.spec):
        if piece.body in by_name:
            grown[by_name[piece.body]] = max(float(grown[by_name[piece.body]]), piece.grown_m)
    return grown
