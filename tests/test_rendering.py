import mujoco
import numpy as np
import pytest

from cadgrasp.errors import CadGraspError, FormatError
from cadgrasp.formats.views import load_view, save_view
from cadgrasp.geometry import quat_to_matrix
from cadgrasp.objects import get_object_set, mesh_parts
from cadgrasp.rendering import (
    CameraIntrinsics,
    CloudConfig,
    SceneRenderer,
    add_depth_noise,
    backproject,
    look_at,
    sample_views,
    view_to_observation,
)
from cadgrasp.rendering.pointcloud import to_table
from cadgrasp.scenes.generate import generate_scene
from cadgrasp.structures import PrimitiveAsset

SMALL = CameraIntrinsics().resized(160, 120)


@pytest.fixture(scope="module")
def prim_scene():
    return generate_scene(get_object_set("primitives"), "dense", 21)


@pytest.fixture(scope="module")
def mesh_scene():
    return generate_scene(get_object_set("random_urdfs"), "dense", 22)


def _gl_or_skip():
    try:
        ctx = mujoco.GLContext(8, 8)
        ctx.free()
    except Exception as exc:
        pytest.skip(f"no OpenGL context on this machine: {exc}")


def test_look_at_and_view_sampler():
    T = look_at(np.array([0.5, 0.2, 0.6]), np.zeros(3))
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    p_cam = np.linalg.inv(T) @ np.array([0, 0, 0, 1.0])
    assert p_cam[0] == pytest.approx(0, abs=1e-12) and p_cam[1] == pytest.approx(0, abs=1e-12) and p_cam[2] > 0
    assert (T[:3, :3] @ [0, 1, 0])[2] < 0  # image 'down' points down in the world
    Ts = sample_views(32, seed=1)
    np.testing.assert_array_equal(Ts, sample_views(32, seed=1))
    dist = np.linalg.norm(Ts[:, :3, 3], axis=1)
    el = np.degrees(np.arcsin(Ts[:, 2, 3] / dist))
    assert np.all((dist > 0.5) & (dist < 0.9)) and np.all((el > 30) & (el < 85))


def test_intrinsics_resize_keeps_the_field_of_view():
    c = CameraIntrinsics()
    s = c.resized(320, 240)
    assert s.fx == pytest.approx(c.fx / 2) and s.cx == pytest.approx(159.5)
    with pytest.raises(CadGraspError):
        CameraIntrinsics(width=0)


def test_gl_and_raycast_depth_agree(mesh_scene):
    _gl_or_skip()
    gl = SceneRenderer(mesh_scene, SMALL, backend="gl")
    rc = SceneRenderer(mesh_scene, SMALL, backend="raycast")
    assert gl.backend == "gl" and rc.backend == "raycast"
    for T in sample_views(3, seed=2):
        a, b = gl.render(T), rc.render(T)
        both = (a.depth > 0) & (b.depth > 0)
        assert both.mean() > 0.99 and ((a.depth > 0) != (b.depth > 0)).mean() < 0.001
        assert np.median(np.abs(a.depth - b.depth)[both]) < 1e-5
        assert np.percentile(np.abs(a.depth - b.depth)[both], 99) < 1e-4
        assert (a.segmentation == b.segmentation).mean() > 0.995
    gl.close()


def _primitive_sdf(p_local: np.ndarray, asset: PrimitiveAsset) -> np.ndarray:
    s = np.asarray(asset.size)
    if asset.kind == "box":
        q = np.abs(p_local) - s
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
    if asset.kind == "sphere":
        return np.linalg.norm(p_local, axis=1) - s[0]
    if asset.kind == "cylinder":
        d = np.stack([np.linalg.norm(p_local[:, :2], axis=1) - s[0], np.abs(p_local[:, 2]) - s[1]], 1)
        return np.linalg.norm(np.maximum(d, 0), axis=1) + np.minimum(d.max(1), 0)
    if asset.kind == "capsule":
        c = np.zeros_like(p_local)  # closest point on the axis segment
        c[:, 2] = np.clip(p_local[:, 2], -s[1], s[1])
        return np.linalg.norm(p_local - c, axis=1) - s[0]
    # ellipsoid: first-order distance estimate (exact on the surface, where it is 0)
    k0 = np.linalg.norm(p_local / s, axis=1)
    k1 = np.linalg.norm(p_local / s**2, axis=1)
    return k0 * (k0 - 1) / k1


@pytest.mark.parametrize("backend", ["raycast", "gl"])
def test_back_projected_points_lie_on_the_labelled_geometry(prim_scene, backend):
    if backend == "gl":
        _gl_or_skip()
    r = SceneRenderer(prim_scene, SMALL, backend=backend)
    view = r.render(sample_views(1, seed=4)[0])
    pc, idx = backproject(view)
    pt = to_table(pc, view.T_table_camera)
    lab = view.segmentation.reshape(-1)[idx]
    assert np.abs(pt[lab == 0, 2]).max() < 0.002  # table points on z = 0
    assert len(set(lab[lab > 0].tolist())) >= len(prim_scene.objects) // 2
    for k, obj in enumerate(prim_scene.objects):
        sel = lab == k + 1
        if not sel.any():
            continue
        R = quat_to_matrix(obj.quat_wxyz)
        local = (pt[sel] - obj.position) @ R
        assert np.abs(_primitive_sdf(local, obj.asset)).max() < 0.002, obj


def _point_triangle_distance(p, a, b, c):
    ab, ac, ap = b - a, c - a, p - a
    n = np.cross(ab, ac)
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-18
    proj = p - np.einsum("ij,ij->i", ap, n)[:, None] * n
    inside = np.ones(len(a), bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("ij,ij->i", np.cross(v - u, proj - u), n) >= -1e-12

    def seg(u, v):
        t = np.clip(np.einsum("ij,ij->i", p - u, v - u) / np.maximum(np.einsum("ij,ij->i", v - u, v - u), 1e-18), 0, 1)
        return np.linalg.norm(p - (u + t[:, None] * (v - u)), axis=1)

    edge = np.minimum(np.minimum(seg(a, b), seg(b, c)), seg(c, a))
    return np.where(inside, np.abs(np.einsum("ij,ij->i", ap, n)), edge).min()


def test_back_projected_points_lie_on_mesh_surfaces(mesh_scene):
    """Within 2 mm of the labelled object's convex parts (MuJoCo renders each part's hull)."""
    r = SceneRenderer(mesh_scene, SMALL, backend="raycast")
    view = r.render(sample_views(1, seed=5)[0])
    pc, idx = backproject(view)
    pt = to_table(pc, view.T_table_camera)
    lab = view.segmentation.reshape(-1)[idx]
    rng = np.random.default_rng(0)
    checked = 0
    for k, obj in enumerate(mesh_scene.objects):
        sel = np.flatnonzero(lab == k + 1)
        if not len(sel):
            continue
        R = quat_to_matrix(obj.quat_wxyz)
        parts = mesh_parts(obj.asset)
        # MuJoCo recentres each mesh on its centroid, then places the geom so the body frame is unchanged
        tris = [V[F] for V, F in parts]
        tri = np.concatenate(tris) * obj.scale
        a, b, c = (tri[:, i] @ R.T + obj.position for i in range(3))
        for i in rng.choice(sel, size=min(15, len(sel)), replace=False):
            assert _point_triangle_distance(pt[i], a, b, c) < 0.002
            checked += 1
    assert checked > 30


def test_workspace_crop_and_resampling(prim_scene):
    r = SceneRenderer(prim_scene, SMALL, backend="raycast")
    view = r.render(sample_views(1, seed=6)[0])
    obs = view_to_observation(view, CloudConfig(n_points=5000), seed=1)
    assert obs.points_table.shape == (5000, 3) and obs.points_table.dtype == np.float32
    # the box of every foreground pixel of the view (not of the drawn points: a draw can miss its extremes)
    pc, idx = backproject(view)
    fg = to_table(pc, view.T_table_camera)[view.segmentation.reshape(-1)[idx] > 0]
    lo, hi = fg.min(0) - 0.2, fg.max(0) + 0.2
    assert (obs.labels > 0).any()
    assert np.all(obs.points_table >= lo - 1e-6) and np.all(obs.points_table <= hi + 1e-6)
    np.testing.assert_allclose(
        obs.points_camera, to_table(obs.points_table, np.linalg.inv(view.T_table_camera)), atol=1e-5
    )
    np.testing.assert_array_equal(view_to_observation(view, CloudConfig(5000), 1).points_table, obs.points_table)


def test_noise_model_is_seeded_and_off_by_default(prim_scene):
    r = SceneRenderer(prim_scene, SMALL, backend="raycast")
    view = r.render(sample_views(1, seed=7)[0])
    assert not view.noise
    n1, n2 = add_depth_noise(view, 3), add_depth_noise(view, 3)
    np.testing.assert_array_equal(n1.depth, n2.depth)
    both = (n1.depth > 0) & (view.depth > 0)
    err = (n1.depth - view.depth)[both]
    assert n1.noise and 0.0005 < np.std(err) < 0.005 and abs(np.mean(err)) < 0.0005
    assert (n1.depth == 0).sum() > (view.depth == 0).sum()  # some dropout


def test_view_file_roundtrip_and_errors(tmp_path, prim_scene):
    r = SceneRenderer(prim_scene, SMALL, backend="raycast")
    view = r.render(sample_views(1, seed=8)[0], view_index=3)
    save_view(view, tmp_path / "v.npz")
    v2 = load_view(tmp_path / "v.npz")
    np.testing.assert_array_equal(v2.depth, view.depth)
    np.testing.assert_array_equal(v2.segmentation, view.segmentation)
    assert v2.view_index == 3 and v2.backend == "raycast"
    (tmp_path / "bad.npz").write_bytes(b"garbage")
    with pytest.raises(FormatError, match="corrupt"):
        load_view(tmp_path / "bad.npz")
    view.depth = view.depth * 1000  # millimetres
    save_view(view, tmp_path / "mm.npz")
    with pytest.raises(FormatError, match="millimetres"):
        load_view(tmp_path / "mm.npz")
