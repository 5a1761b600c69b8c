"""Differentiable signed distances to a scene's complete geometry, for grasp synthesis.

Every object geom in MuJoCo is convex (primitives, and meshes, which collide as their convex hulls), so
the scene is a union of convex pieces:
* meshes become polytopes {x : n_k . x <= d_k} (the hull facets, coplanar ones merged, in the geom
  frame); sdf(x) = max_k (n_k . x - d_k) is exact inside and a lower bound outside (exact in front of
  a facet);
* boxes, spheres, capsules and cylinders use their exact analytic SDF; ellipsoids the usual
  first-order approximation (exact on the surface, sign always right).
The table is the half-space z <= 0 of the table frame. All lengths are metres, all points table frame.

Penetration queries are culled with each piece's bounding sphere: only (point, piece) pairs with the
point inside the sphere are evaluated, so the cost follows the number of hand points near objects, not
points x pieces.
"""

from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np
import torch
from jaxtyping import Float
from scipy.spatial import ConvexHull
from torch import Tensor

from cadgrasp.errors import InputError
from cadgrasp.kinematics.point_sets import geom_mesh
from cadgrasp.scenes.mjcf_scene import object_bodies
from cadgrasp.scenes.surface import sample_geoms, static_scene_model
from cadgrasp.structures import Scene

_G = mujoco.mjtGeom
POLYTOPE, SPHERE, CAPSULE, CYLINDER, ELLIPSOID, BOX = range(6)


def hull_feature_points(vertices: np.ndarray, spacing_m: float = 0.002, crease_deg: float = 10.0) -> np.ndarray:
    """Points (P, 3) on the convex hull's vertices and along its crease edges (facet normals differing by
    more than ``crease_deg``) every ``spacing_m``: where sharp geometry pokes into a neighbour between
    surface samples."""
    hull = ConvexHull(vertices)
    eq = hull.equations
    out = [vertices[hull.vertices]]
    cos_max = np.cos(np.radians(crease_deg))
    seen = set()
    for s, simplex in enumerate(hull.simplices):
        for k, nb in enumerate(hull.neighbors[s]):
            a, b = sorted(int(v) for v in np.delete(simplex, k))
            if (a, b) in seen or eq[s, :3] @ eq[nb, :3] > cos_max:
                continue
            seen.add((a, b))
            n = int(np.linalg.norm(vertices[b] - vertices[a]) / spacing_m)
            if n > 1:
                t = np.arange(1, n)[:, None] / n
                out.append(vertices[a] + t * (vertices[b] - vertices[a]))
    return np.concatenate(out)


MAX_PLANES = 32


def _hull_planes(vertices: np.ndarray, max_planes: int = MAX_PLANES) -> np.ndarray:
    """(K <= max_planes, 4) facet planes [n, d] (n . x <= d inside) of the convex hull of (V, 3) points.

    Coplanar facets are merged; beyond ``max_planes`` a farthest-point subset of the normals is kept.
    Dropping half-spaces only grows the polytope, so penetration stays conservative (the cost of every
    SDF query is linear in K, and curved hulls have a hundred facets or more)."""
    eq = ConvexHull(vertices).equations  # n . x + c <= 0 inside, n unit
    planes = np.concatenate([eq[:, :3], -eq[:, 3:]], 1)
    _, keep = np.unique(np.round(planes, 6), axis=0, return_index=True)
    planes = planes[np.sort(keep)]
    if len(planes) <= max_planes:
        return planes
    pick = [int(np.argmax(planes[:, 3]))]
    dist = np.full(len(planes), np.inf)
    for _ in range(max_planes - 1):
        dist = np.minimum(dist, np.linalg.norm(planes[:, :3] - planes[pick[-1], :3], axis=1))
        pick.append(int(np.argmax(dist)))
    return planes[np.sort(pick)]


def _box(p: Tensor, s: Tensor) -> Tensor:
    q = p.abs() - s
    return q.clamp_min(0).norm(dim=-1) + q.max(-1).values.clamp_max(0)


def _sphere(p: Tensor, s: Tensor) -> Tensor:
    return p.norm(dim=-1) - s[:, 0]


def _capsule(p: Tensor, s: Tensor) -> Tensor:
    z = torch.maximum(torch.minimum(p[:, 2], s[:, 1]), -s[:, 1])
    return torch.cat([p[:, :2], (p[:, 2] - z)[:, None]], -1).norm(dim=-1) - s[:, 0]


def _cylinder(p: Tensor, s: Tensor) -> Tensor:
    dd = torch.stack([p[:, :2].norm(dim=-1) - s[:, 0], p[:, 2].abs() - s[:, 1]], -1)
    return dd.max(-1).values.clamp_max(0) + dd.clamp_min(0).norm(dim=-1)


def _ellipsoid(p: Tensor, s: Tensor) -> Tensor:
    k0 = (p / s).norm(dim=-1)
    return k0 * (k0 - 1) / (p / s**2).norm(dim=-1).clamp_min(1e-9)


_ANALYTIC = {BOX: _box, SPHERE: _sphere, CAPSULE: _capsule, CYLINDER: _cylinder, ELLIPSOID: _ellipsoid}


def polytope_vertices(m: mujoco.MjModel, g: int) -> np.ndarray | None:
    """Vertices (V, 3) [m, geom frame] of a box or mesh geom (whose hull MuJoCo collides); None for the
    smooth primitives, which have no vertices or creases."""
    if m.geom_type[g] == _G.mjGEOM_BOX:
        return np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * m.geom_size[g]
    if m.geom_type[g] == _G.mjGEOM_MESH:
        return geom_mesh(m, g)[0]
    return None


def convex_piece(m: mujoco.MjModel, g: int) -> tuple[int, float, np.ndarray]:
    """(kind, bounding radius [m] about the geom centre, (K, 4) planes in the geom frame) of geom g."""
    t, s = m.geom_type[g], m.geom_size[g]
    planes = np.zeros((1, 4))
    if t == _G.mjGEOM_BOX:
        return BOX, float(np.linalg.norm(s)), planes
    if t == _G.mjGEOM_MESH:
        v = geom_mesh(m, g)[0]
        return POLYTOPE, float(np.linalg.norm(v, axis=1).max()), _hull_planes(v)
    if t == _G.mjGEOM_SPHERE:
        return SPHERE, float(s[0]), planes
    if t == _G.mjGEOM_CAPSULE:
        return CAPSULE, float(s[0] + s[1]), planes
    if t == _G.mjGEOM_CYLINDER:
        return CYLINDER, float(np.hypot(s[0], s[1])), planes
    if t == _G.mjGEOM_ELLIPSOID:
        return ELLIPSOID, float(s.max()), planes
    raise InputError(f"geom type {t} is not supported for synthesis; use a primitive or mesh object")


def pad_planes(plane_list: list[np.ndarray]) -> np.ndarray:
    """Stack (K_i, 4) plane sets to (G, K_max, 4), padding each by repeating its first plane."""
    k_max = max((len(p) for p in plane_list), default=1)
    padded = [np.concatenate([p, np.repeat(p[:1], k_max - len(p), 0)]) for p in plane_list]
    return np.stack(padded) if padded else np.zeros((0, 1, 4))


def local_sdf(kind: Tensor, planes: Tensor, size: Tensor, p: Tensor) -> Tensor:
    """Signed distance [m] of geom-frame points p (M, 3) to convex pieces given per row: kind (M,),
    planes (M, K, 4) (polytopes), MuJoCo size (M, 3)."""
    out = torch.zeros(p.shape[0], dtype=p.dtype, device=p.device)
    poly = (kind == POLYTOPE).nonzero(as_tuple=True)[0]
    if len(poly):
        pl = planes[poly]
        out[poly] = ((pl[..., :3] @ p[poly].unsqueeze(-1)).squeeze(-1) - pl[..., 3]).max(-1).values
    # each kind on its own rows: torch.where would leak NaN gradients from the other kinds' formulas
    for k, fn in _ANALYTIC.items():
        rows = (kind == k).nonzero(as_tuple=True)[0]
        if len(rows):
            out[rows] = fn(p[rows], size[rows])
    return out


def grouped_sdf(
    kind: Tensor,
    planes: Tensor,
    size: Tensor,
    g: Tensor,
    p: Tensor,
    centre: Tensor | None = None,
    rotation: Tensor | None = None,
) -> Tensor:
    """Signed distance [m] of points p (M, 3) to the pieces g (M,) of the tables kind (G,), planes (G, K, 4),
    size (G, 3); p in each piece's frame, or, with ``centre`` (G, 3) and ``rotation`` (G, 3, 3), in the frame those
    pieces are placed in. The same values as ``local_sdf(kind[g], planes[g], size[g], p_local)`` up to float
    rounding (tested), computed one piece at a time over its rows (one (M_g, 3) x (3, K) product) instead of
    gathering (M, K, 4) planes and (M, 3, 3) rotations per point: that gather and its backward were most of a
    synthesis step (scene_penetration: 52 % of it, for ~10,000-140,000 point-piece pairs a call)."""
    M = p.shape[0]
    if M == 0:
        return p.new_zeros(0)
    order = torch.argsort(g, stable=True)
    counts = torch.bincount(g, minlength=kind.shape[0]).tolist()
    kinds = kind.tolist()
    ps = p[order]
    parts, start = [], 0
    for k, c in enumerate(counts):
        if c == 0:
            continue
        x = ps[start : start + c]
        start += c
        if centre is not None and rotation is not None:
            x = (x - centre[k]) @ rotation[k]  # R^T (x - c), row-wise
        if kinds[k] == POLYTOPE:
            parts.append((x @ planes[k, :, :3].T - planes[k, :, 3]).max(-1).values)
        else:
            parts.append(_ANALYTIC[kinds[k]](x, size[k].expand(c, 3)))
    inverse = torch.empty_like(order)
    inverse[order] = torch.arange(M, device=order.device)
    return torch.cat(parts)[inverse]


@dataclass
class ScenePieces:
    """The convex pieces of a scene's objects, world (table) frame, as tensors."""

    kind: Tensor  # (G,) long, POLYTOPE .. ELLIPSOID
    object_index: Tensor  # (G,) long: scene object of each piece
    centre: Tensor  # (G, 3) geom centre [m]
    rotation: Tensor  # (G, 3, 3) geom frame in the table frame
    size: Tensor  # (G, 3) MuJoCo geom size [m]
    planes: Tensor  # (G, K, 4) geom-frame planes [n, d], n . x <= d inside (polytopes only), padded
    bound_radius: Tensor  # (G,) radius of a sphere about ``centre`` enclosing the piece [m]
    surface_points: list[np.ndarray]  # per object (P, 3) area-uniform samples [m]
    surface_normals: list[np.ndarray]  # per object (P, 3) outward unit normals
    features: list[np.ndarray]  # per object (V, 3) points on polytope vertices and crease edges [m]

    @property
    def n_objects(self) -> int:
        return len(self.surface_points)


def build_scene_pieces(
    scene: Scene,
    samples_per_object: int = 1000,
    seed: int = 0,
    device: str | torch.device = "cpu",
    feature_spacing_m: float = 0.004,
) -> ScenePieces:
    """Convex pieces and surface samples of every object at its scene pose."""
    m, d = static_scene_model(scene)
    rng = np.random.default_rng(seed)
    kinds, objs, centres, rots, sizes, plane_list, radii = [], [], [], [], [], [], []
    pts_per_obj, nrm_per_obj, vert_per_obj = [], [], []
    for i, body in enumerate(object_bodies(m, scene)):
        geoms = np.flatnonzero(m.geom_bodyid == body)
        pts, nrm = sample_geoms(m, d, geoms, samples_per_object, rng)
        V = []
        for g in geoms:
            g = int(g)
            R, p = d.geom_xmat[g].reshape(3, 3).copy(), d.geom_xpos[g].copy()
            s = m.geom_size[g].copy()
            try:
                kind, radius, planes = convex_piece(m, g)
            except InputError as exc:
                raise InputError(f"object {scene.objects[i].name!r}: {exc}") from None
            v = polytope_vertices(m, g)
            if v is not None:
                V.append(hull_feature_points(v, feature_spacing_m) @ R.T + p)
            kinds.append(kind)
            objs.append(i)
            centres.append(p)
            rots.append(R)
            sizes.append(s)
            plane_list.append(planes)
            radii.append(radius)
        pts_per_obj.append(pts)
        nrm_per_obj.append(nrm)
        vert_per_obj.append(np.concatenate(V) if V else np.zeros((0, 3)))
    planes = pad_planes(plane_list)
    f = lambda a, dt=torch.float32: torch.as_tensor(np.asarray(a), dtype=dt, device=device)  # noqa: E731
    return ScenePieces(
        kind=f(kinds, torch.long).reshape(-1),
        object_index=f(objs, torch.long).reshape(-1),
        centre=f(centres).reshape(-1, 3),
        rotation=f(rots).reshape(-1, 3, 3),
        size=f(sizes).reshape(-1, 3),
        planes=f(planes),
        bound_radius=f(radii).reshape(-1),
        surface_points=pts_per_obj,
        surface_normals=nrm_per_obj,
        features=vert_per_obj,
    )


def piece_sdf(pieces: ScenePieces, x: Float[Tensor, "M 3"], g: Tensor) -> Float[Tensor, " M"]:
    """Signed distance [m] of each point x[i] (table frame) to piece g[i] (negative inside)."""
    return grouped_sdf(pieces.kind, pieces.planes, pieces.size, g, x, pieces.centre, pieces.rotation)


def _sphere_pairs(pieces: ScenePieces, flat: Tensor, radius: Tensor) -> tuple[Tensor, Tensor]:
    """Every (point, piece) pair (i, g) with flat[i] (M, 3) within ``radius`` (G,) of the piece's centre, in
    row-major order, found from the whole (M, G) table: the points outside the box around all spheres first (most
    of a hand's points), then squared distances by one product (cdist's root and its (M, G) temporaries cost 10 %
    of a synthesis step)."""
    c = pieces.centre
    inside = ((flat >= (c - radius[:, None]).min(0).values) & (flat <= (c + radius[:, None]).max(0).values)).all(1)
    rows = inside.nonzero(as_tuple=True)[0]
    f = flat[rows]
    d2 = torch.addmm((c * c).sum(1), f, c.T, alpha=-2).add_((f * f).sum(1, keepdim=True))
    i, g = (d2 < radius * radius).nonzero(as_tuple=True)
    return rows[i], g


SEARCH_EPS_M = 1e-4
"""[m] how much wider than its spheres a sphere search looks before the exact elementwise test."""


@dataclass
class NearPairs:
    """Candidate pairs of a sphere search whose spheres or query points move a little per call (an optimizer's
    hand), found with every sphere grown by ``slack_m`` and reused while nothing has moved more than half of that
    since: the whole search was a third of a synthesis step, and an Adam step moves the hand by about a
    millimetre. A reused list holds every pair the full search would find (what is within r now was within
    r + slack / 2 at the search), and the caller keeps only the pairs inside the exact spheres by one elementwise
    test, so its values are the same with or without the reuse (tested). Used for the scene penetration of the
    hand's points (:func:`scene_penetration`) and the scene points in the hand (``points_in_hand``)."""

    slack_m: float = 0.01
    searches: int = 0
    """Full searches made (a refresh when something moved too far or the count changed)."""
    calls: int = 0
    _ref: Tensor | None = field(default=None, repr=False)
    _pairs: tuple[Tensor, Tensor] | None = field(default=None, repr=False)

    def candidates(
        self, moving: Float[Tensor, "M 3"], search: Callable[[float], tuple[Tensor, Tensor]]
    ) -> tuple[Tensor, Tensor]:
        """A superset of the pairs ``search(0)`` would find: ``search(slack_m)``'s, made when ``moving`` (the
        positions that move: query points or sphere centres [m]) has moved half the slack since the last one."""
        self.calls += 1
        stale = self._ref is None or self._ref.shape != moving.shape
        if not stale:
            stale = bool((moving - self._ref).square().sum(1).max() >= (0.5 * self.slack_m) ** 2)
        if stale:
            self._ref = moving.clone()
            self._pairs = search(self.slack_m)
            self.searches += 1
        assert self._pairs is not None
        return self._pairs


def scene_penetration(
    pieces: ScenePieces,
    points: Float[Tensor, "B N 3"],
    margin_m: float = 0.0,
    exclude_table: bool = False,
    near: NearPairs | None = None,
) -> Float[Tensor, "B N"]:
    """Penetration depth [m] (>= 0) of each point into the scene grown by ``margin_m``: the sum over
    the pieces that it is within the margin of of (margin - sdf), plus (margin - z) below z = margin.
    A piece counts for the points within its bounding sphere grown by the margin. ``near`` reuses an earlier
    call's candidate pairs (:class:`NearPairs`; the same depths)."""
    B, N, _ = points.shape
    flat = points.reshape(-1, 3)
    depth = torch.zeros(B * N, dtype=points.dtype, device=points.device)
    if len(pieces.kind):
        with torch.no_grad():
            r = pieces.bound_radius + margin_m

            def search(slack: float) -> tuple[Tensor, Tensor]:
                # at least a hair wider than the spheres: the product's rounding must not lose a pair
                return _sphere_pairs(pieces, flat, r + max(slack, SEARCH_EPS_M))

            i, g = search(0.0) if near is None else near.candidates(flat.detach(), search)
            # every pair decided by one elementwise formula, so a full and a reused search keep the same pairs
            keep = ((flat[i] - pieces.centre[g]).square().sum(1) < (r * r)[g]).nonzero(as_tuple=True)[0]
            i, g = i[keep], g[keep]
        if len(i):
            d = torch.relu(margin_m - piece_sdf(pieces, flat[i], g))
            depth = depth.index_add(0, i, d)
    if not exclude_table:
        depth = depth + torch.relu(margin_m - flat[:, 2])
    return depth.reshape(B, N)


def object_sdf(
    pieces: ScenePieces, points: Float[Tensor, "B F 3"], obj: int
) -> tuple[Float[Tensor, "B F"], Float[Tensor, "B F 3"]]:
    """Signed distance [m] to one object (the union of its pieces) and the outward unit normal (the
    SDF gradient, no graph) at each point."""
    gs = (pieces.object_index == obj).nonzero(as_tuple=True)[0]
    if len(gs) == 0:
        raise InputError(f"object {obj} has no geometry; check its asset in the scene file")
    B, F, _ = points.shape
    flat = points.reshape(-1, 3)
    M = flat.shape[0]

    def sdf(x: Tensor) -> Tensor:
        xx = x.repeat(len(gs), 1)
        gg = gs.repeat_interleave(M)
        return piece_sdf(pieces, xx, gg).reshape(len(gs), M).min(0).values

    with torch.enable_grad():
        xg = flat.detach().requires_grad_(True)
        n = torch.autograd.grad(sdf(xg).sum(), xg)[0]
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    return sdf(flat).reshape(B, F), n.reshape(B, F, 3)
