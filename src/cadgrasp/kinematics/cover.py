"""Geometry that covers a hand's real links: its collision geoms, each grown to contain the visual mesh around it.

A hand's MJCF collision geometry is a simplification and does not always contain the link it stands for:
LEAP's boxes leave up to 10 mm of its palm mesh and 2-7 mm of its finger meshes outside, Allegro's boxes and
capsules up to 9 mm of its links (``docs/evaluator.md``, "What the judge checks at the grasp pose"). A check of
penetration at the grasp pose on the collision geometry alone would miss exactly those parts.

The cover: every vertex of a link's visual mesh that lies outside all of the link's collision geoms goes to the
nearest one, and each geom grows just enough to contain them: to the convex hull of its own points (a box's
corners, a mesh's vertices) and its vertices; a geom that took none stays as it is. The cover
contains every visual vertex and keeps the shape the collision geoms give the link. (A convex hull of a whole
concave visual mesh would not: LEAP's index base hull reaches 14 mm into the middle finger, which the real
meshes clear by 14 mm, at the zero pose.)
"""

import functools
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial import ConvexHull

from cadgrasp.geometry.rotations import matrix_to_quat, quat_to_matrix
from cadgrasp.kinematics.mjcf import load_hand_spec
from cadgrasp.kinematics.spec import HandSpec

COVER_PREFIX = "cover_"
"""Name prefix of the geoms :func:`add_cover_geoms` adds (``cover_<collision geom index>``)."""
_G = mujoco.mjtGeom


@dataclass(frozen=True)
class CoverPiece:
    """One convex piece of the cover, on one body, in that body's frame."""

    body: str
    box: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    """(centre (3,), rotation (3, 3) body <- box, half-size (3,)) [m] of a grown box; None for a hull."""
    hull: np.ndarray | None
    """(V, 3) hull vertices [m] of a grown non-box geom; None for a box."""
    grown_m: float
    """How far the farthest visual vertex it took in was outside the collision geom [m] (0: not grown)."""
    frame_rotation: np.ndarray | None = None
    """(3, 3) body <- geom rotation of the collision geom it grew from (a hull's :meth:`bounding_box` axes)."""

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(centre, rotation, half-size) of the piece's bounding box in its collision geom's axes (a box: itself):
        the cheap, slightly larger stand-in of the piece that the self-penetration energy uses."""
        if self.box is not None:
            return self.box
        R = self.frame_rotation
        local = self.hull @ R
        lo, hi = local.min(0), local.max(0)
        return R @ ((lo + hi) / 2), R, (hi - lo) / 2

    def points(self) -> np.ndarray:
        """(V, 3) points whose convex hull is the piece [m] (a box: its 8 corners)."""
        if self.hull is not None:
            return self.hull
        return box_corners(*self.box)


def box_corners(centre: np.ndarray, rotation: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the box (centre (3,), rotation (3, 3) frame <- box, half-size (3,)) in its frame [m]."""
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return (signs * half) @ rotation.T + centre


@functools.lru_cache(maxsize=8)
def cover_pieces(spec: HandSpec) -> tuple[CoverPiece, ...]:
    """The cover of every collision geom of the hand, in the order of the collision-only model's geoms.

    Computed once per hand and process (parsing the visual meshes takes about a second for LEAP)."""
    m = load_hand_spec(spec, keep_visual=True).compile()
    visual = (m.geom_contype == 0) & (m.geom_conaffinity == 0)
    pieces = []
    for b in range(1, m.nbody):
        colliders = np.flatnonzero(~visual & (m.geom_bodyid == b))
        meshes = [int(g) for g in np.flatnonzero(visual & (m.geom_bodyid == b)) if m.geom_type[g] == _G.mjGEOM_MESH]
        p = np.concatenate([geom_points(m, g) for g in meshes]) if meshes else np.zeros((0, 3))
        owner = np.zeros(len(p), int)
        outside = np.zeros(len(p))
        if len(colliders) and len(p):
            dist = np.stack([_distance_to_geom(m, int(g), p) for g in colliders], 1)  # (V, G)
            owner, outside = np.argmin(dist, 1), dist.min(1)
        for k, g in enumerate(colliders):
            # every vertex nearest this geom joins its hull (an inner sampling of a capsule's cap could leave one
            # just inside the capsule outside the hull); a box no vertex pokes out of stays the box
            grown = float(outside[owner == k].max(initial=0.0))
            pieces.append(_grow(m, int(g), p[owner == k] if grown > 0 else p[:0], max(grown, 0.0)))
    return tuple(pieces)


def _grow(m: mujoco.MjModel, g: int, extra: np.ndarray, grown: float) -> CoverPiece:
    body = m.body(m.geom_bodyid[g]).name
    if m.geom_type[g] == _G.mjGEOM_BOX and not len(extra):  # nothing outside it: the box itself
        return CoverPiece(
            body, (m.geom_pos[g].copy(), quat_to_matrix(m.geom_quat[g]), m.geom_size[g].copy()), None, 0.0
        )
    hull = _hull(np.concatenate([geom_points(m, g), extra]))
    return CoverPiece(body, None, hull, grown, quat_to_matrix(m.geom_quat[g]))


def geom_points(m: mujoco.MjModel, g: int) -> np.ndarray | None:
    """Points (V, 3) in the body frame whose hull is collision geom g (boxes by their corners, meshes by their
    vertices, capsules, cylinders and spheres by a ring sampling); None for a plane."""
    t = int(m.geom_type[g])
    G = mujoco.mjtGeom
    s = m.geom_size[g]
    R, pos = quat_to_matrix(m.geom_quat[g]), m.geom_pos[g]
    if t == int(G.mjGEOM_BOX):
        return box_corners(pos, R, s)
    if t == int(G.mjGEOM_MESH):
        mid = m.geom_dataid[g]
        local = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]].astype(float)
    elif t in (int(G.mjGEOM_CAPSULE), int(G.mjGEOM_CYLINDER), int(G.mjGEOM_SPHERE), int(G.mjGEOM_ELLIPSOID)):
        r, half = s[0], (s[1] if t in (G.mjGEOM_CAPSULE, G.mjGEOM_CYLINDER) else 0.0)
        u = np.random.default_rng(0).normal(size=(200, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        if t == int(G.mjGEOM_ELLIPSOID):
            local = u * s
        elif t == int(G.mjGEOM_CYLINDER):
            a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
            ring = np.stack([r * np.cos(a), r * np.sin(a)], 1)
            local = np.concatenate([np.c_[ring, np.full(24, z)] for z in (-half, half)])
        else:
            local = np.concatenate([u * r + [0, 0, half], u * r - [0, 0, half]])
    else:
        return None
    return local @ R.T + pos


def _distance_to_geom(m: mujoco.MjModel, g: int, p: np.ndarray) -> np.ndarray:
    """Signed distance [m] of body-frame points p (V, 3) to collision geom g: exact for boxes, spheres, capsules and
    cylinders; for a mesh, by its hull's planes (exact inside, a lower bound outside, so its sign is right)."""
    x = (p - m.geom_pos[g]) @ quat_to_matrix(m.geom_quat[g])  # geom frame
    t, s = int(m.geom_type[g]), m.geom_size[g]
    if t == int(_G.mjGEOM_BOX):
        q = np.abs(x) - s
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
    if t == int(_G.mjGEOM_SPHERE):
        return np.linalg.norm(x, axis=1) - s[0]
    if t == int(_G.mjGEOM_CAPSULE):
        z = np.clip(x[:, 2], -s[1], s[1])
        return np.linalg.norm(x - np.c_[np.zeros((len(x), 2)), z], axis=1) - s[0]
    if t == int(_G.mjGEOM_CYLINDER):
        q = np.c_[np.linalg.norm(x[:, :2], axis=1) - s[0], np.abs(x[:, 2]) - s[1]]
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
    if t == int(_G.mjGEOM_MESH):
        local = (geom_points(m, g) - m.geom_pos[g]) @ quat_to_matrix(m.geom_quat[g])
        eq = ConvexHull(local, qhull_options="Pp").equations
        return (x @ eq[:, :3].T + eq[:, 3]).max(1)
    q = np.abs(x - m.geom_aabb[g, :3]) - m.geom_aabb[g, 3:]  # anything else: its bounding box
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)


def _hull(p: np.ndarray) -> np.ndarray:
    """The vertices of the convex hull of points p (V, 3)."""
    return p[ConvexHull(p, qhull_options="Pp").vertices]


def add_cover_geoms(mjs: mujoco.MjSpec, spec: HandSpec) -> int:
    """Add the cover of ``spec`` to a (collision-only) hand ``MjSpec`` as geoms that never collide
    (contype = conaffinity = 0, group 4, no mass): the judge queries them with ``mj_geomDistance`` only, so the
    simulation is unchanged. Returns how many were added."""
    bodies = {b.name: b for b in mjs.bodies}
    for k, piece in enumerate(cover_pieces(spec)):
        body = bodies[piece.body]
        if not body.explicitinertial:  # a massless geom must not change the body's inertia
            raise ValueError(f"body {piece.body!r} has no explicit inertia; load the hand with load_hand_spec first")
        name = f"{COVER_PREFIX}{k}"
        if piece.box is not None:
            c, R, h = piece.box
            g = body.add_geom(name=name, type=_G.mjGEOM_BOX, size=h, pos=c)
            g.quat = matrix_to_quat(R)
        else:
            mesh = mjs.add_mesh(name=name)
            mesh.uservert = piece.hull.astype(np.float32).ravel().tolist()
            g = body.add_geom(name=name, type=_G.mjGEOM_MESH, meshname=name)
        g.contype = g.conaffinity = 0
        g.group = 4
        g.mass = 0.0
        g.density = 0.0
    return len(cover_pieces(spec))
