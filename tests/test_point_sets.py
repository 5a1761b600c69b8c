import mujoco
import numpy as np
import pytest
import torch

from cadgrasp.geometry import quat_to_matrix
from cadgrasp.kinematics import HandModel, PointSetConfig, sample_hand_point_sets, transform_link_points
from conftest import HANDS


def _geom_frame(m, g, p_body, n_body):
    R = quat_to_matrix(m.geom_quat[g])
    return (p_body - m.geom_pos[g]) @ R, n_body @ R


def _point_triangle_distance(p, a, b, c):
    """Distance from p (3,) to triangles (T, 3) a, b, c: slow and obvious (projection + edges)."""
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d_plane = np.einsum("ij,ij->i", p - a, n)
    proj = p - d_plane[:, None] * n

    def inside(x):
        s = [np.einsum("ij,ij->i", np.cross(v1 - v0, x - v0), n) for v0, v1 in ((a, b), (b, c), (c, a))]
        return (s[0] >= -1e-12) & (s[1] >= -1e-12) & (s[2] >= -1e-12)

    def seg(x, u, v):
        t = np.clip(np.einsum("ij,ij->i", x - u, v - u) / np.einsum("ij,ij->i", v - u, v - u), 0, 1)
        return np.linalg.norm(x - (u + t[:, None] * (v - u)), axis=1)

    edge = np.minimum(np.minimum(seg(p[None], a, b), seg(p[None], b, c)), seg(p[None], c, a))
    return np.where(inside(proj), np.abs(d_plane), edge).min()


@pytest.mark.parametrize("hand", HANDS)
def test_points_lie_on_collision_surfaces_with_outward_normals(hand):
    hm = HandModel(hand, dtype=torch.float64)
    ps = sample_hand_point_sets(hm, PointSetConfig(points_per_link=64, seed=1))
    m = hm.mj_model
    P, N, G = ps.surface_points.numpy(), ps.surface_normals.numpy(), ps.surface_geom
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-9)
    rng = np.random.default_rng(0)
    for i in rng.choice(len(P), size=200, replace=False):
        g = int(G[i])
        p, n = _geom_frame(m, g, P[i], N[i])
        s = m.geom_size[g]
        t = m.geom_type[g]
        if t == mujoco.mjtGeom.mjGEOM_BOX:
            q = np.abs(p) - s
            sdf = np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0)
            assert abs(sdf) < 1e-9
            axis = int(np.argmax(np.abs(n)))
            assert abs(abs(p[axis]) - s[axis]) < 1e-9 and np.sign(p[axis]) == np.sign(n[axis])
        elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
            closest = np.array([0, 0, np.clip(p[2], -s[1], s[1])])
            assert abs(np.linalg.norm(p - closest) - s[0]) < 1e-9
            np.testing.assert_allclose(n, (p - closest) / s[0], atol=1e-9)
        elif t == mujoco.mjtGeom.mjGEOM_MESH:
            mid = m.geom_dataid[g]
            v = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]].astype(float)
            f = m.mesh_face[m.mesh_faceadr[mid] : m.mesh_faceadr[mid] + m.mesh_facenum[mid]]
            assert _point_triangle_distance(p, v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]) < 1e-6
        else:
            pytest.fail(f"unexpected geom type {t}")
    # outward: normals of a mesh point away from its centre on average
    mesh_pts = [i for i in range(len(P)) if m.geom_type[G[i]] == mujoco.mjtGeom.mjGEOM_MESH]
    for i in mesh_pts[:50]:
        p, n = _geom_frame(m, int(G[i]), P[i], N[i])
        assert np.dot(p, n) > -2e-3  # tip meshes are near-convex around the geom origin


@pytest.mark.parametrize("hand", HANDS)
def test_counts_seed_and_palmar_subset(hand):
    hm = HandModel(hand)
    cfg = PointSetConfig(points_per_link=32, seed=3)
    a, b = sample_hand_point_sets(hm, cfg), sample_hand_point_sets(hm, cfg)
    assert torch.equal(a.surface_points, b.surface_points)
    assert a.surface_points.shape == (32 * len(hm.links), 3)
    c = sample_hand_point_sets(hm, PointSetConfig(points_per_link=32, seed=4))
    assert not torch.equal(a.surface_points, c.surface_points)
    assert 0 < int(a.palmar_mask.sum()) < len(a.palmar_mask)
    assert set(a.palmar_link.tolist()) == set(range(len(hm.links)))  # every link has a grasping side
    assert a.keypoints.shape[0] == a.keypoint_radius.shape[0] == a.keypoint_link.shape[0] > len(hm.links) // 2
    assert torch.all(a.keypoint_radius > 0)


def test_palmar_points_face_the_grasping_side():
    """At the open pose the palm's palmar points have normals along palm -z."""
    hm = HandModel("leap", dtype=torch.float64)
    ps = sample_hand_point_sets(hm)
    T_root = hm.root_from_palm(torch.eye(4, dtype=torch.float64)[None])
    poses = hm.forward_kinematics(torch.zeros(1, 16, dtype=torch.float64), T_root)
    palm = hm.link_index("palm")
    sel = ps.palmar_mask & (ps.surface_link == palm)
    R = poses[0, palm, :3, :3]
    n_palm = ps.surface_normals[sel] @ R.T
    assert torch.all(n_palm[:, 2] < -0.6)
    pts = transform_link_points(poses, ps.surface_points, ps.surface_link)
    assert pts.shape == (1, len(ps.surface_points), 3)
