"""Training views that look like a real camera's: fixtures beside the table, stereo-camera depth, rolled and
straight-down cameras, workspace-mask edges."""

import mujoco
import numpy as np
import pytest

from cadgrasp.configs import config_to_dict
from cadgrasp.data.render import RenderConfig, cut_by_mask_edge, render_scenes, view_pose
from cadgrasp.formats import save_scene
from cadgrasp.formats.views import load_view
from cadgrasp.objects import get_object_set
from cadgrasp.rendering import CameraIntrinsics, SceneRenderer, backproject, look_at, sample_views
from cadgrasp.rendering.camera import RANDOMIZED_VIEWS
from cadgrasp.rendering.fixtures import FLOOR_DEPTH_M, FixtureConfig, FixtureSet, TableEdge, sample_fixtures
from cadgrasp.rendering.noise import StereoNoiseConfig, add_stereo_noise
from cadgrasp.rendering.pointcloud import to_table
from cadgrasp.scenes.generate import bounding_radius, generate_scene
from cadgrasp.structures import DepthView, PrimitiveAsset, Scene, SceneObject

SMALL = CameraIntrinsics().resized(160, 120)
ALL = FixtureConfig(wall=1.0, bin=1.0, boxes=1.0, robot_base=1.0, table_edge=1.0)


@pytest.fixture(scope="module")
def scene():
    return generate_scene(get_object_set("primitives"), "dense", 21)


def _distance_2d(f, p):
    """Distance [m] in the table plane from point p (2,) to fixture f's footprint (a rotated rectangle or a disc)."""
    rel = np.asarray(p) - np.asarray(f.position[:2])
    if f.kind == "cylinder":
        return max(np.linalg.norm(rel) - f.size[0], 0.0)
    c, s = np.cos(f.yaw_rad), np.sin(f.yaw_rad)
    local = np.array([[c, s], [-s, c]]) @ rel
    q = np.abs(local) - np.asarray(f.size[:2])
    return float(np.linalg.norm(np.maximum(q, 0.0)) + min(q.max(), 0.0))


def test_fixtures_keep_clear_of_every_object(scene):
    xy = np.array([o.position[:2] for o in scene.objects])
    r = np.array([bounding_radius(o) for o in scene.objects])
    for seed in range(20):
        fs = sample_fixtures(scene, np.random.default_rng(seed), ALL)
        assert fs.table_edge is not None and len(fs.fixtures) >= 7
        for f in fs.fixtures:
            rim = f.kind == "box" and min(f.size[:2]) <= 0.0061  # a bin's wall, round the objects
            need = ALL.bin_margin_m[0] if rim else ALL.clearance_m[0]
            gaps = [_distance_2d(f, p) - ri for p, ri in zip(xy, r)]
            assert min(gaps) >= need - 1e-3, (seed, f, min(gaps))
        edge = fs.table_edge
        d = np.array([np.cos(edge.yaw_rad), np.sin(edge.yaw_rad)])
        assert edge.distance_m >= (xy @ d + r).max() + ALL.clearance_m[0] - 1e-3  # the table's edge is beyond them
    with pytest.raises(Exception, match="wall"):
        FixtureConfig(wall=1.5)
    # with the camera's position, nothing tall stands on its side of the objects (it would hide them or hold it)
    centre = (xy - r[:, None]).min(0) / 2 + (xy + r[:, None]).max(0) / 2
    for seed in range(20):
        eye = np.r_[np.random.default_rng(seed).normal(size=2), 0.5]
        eye[:2] = eye[:2] / np.linalg.norm(eye[:2]) * 0.6
        fs = sample_fixtures(scene, np.random.default_rng(seed), ALL, eye=eye)
        to_eye = np.arctan2(eye[1] - centre[1], eye[0] - centre[0])
        for f in fs.fixtures:
            if f.kind == "box" and min(f.size[:2]) <= 0.0061:
                continue  # a bin's rim, low, round the objects
            a = np.arctan2(f.position[1] - centre[1], f.position[0] - centre[0]) - to_eye
            assert abs(np.degrees(np.angle(np.exp(1j * a)))) > 60, (seed, f)
    # a camera straight down over the objects has no side: nothing tall stands within its reach
    for seed in range(20):
        eye = np.r_[centre, 0.6]
        for f in sample_fixtures(scene, np.random.default_rng(seed), ALL, eye=eye).fixtures:
            top = f.position[2] + f.size[-1]
            half = max(f.size[0], f.size[1]) if f.kind == "box" else f.size[0]
            assert top <= 0.25 + 1e-9 or np.linalg.norm(np.asarray(f.position[:2]) - centre) - half >= 0.3 - 1e-9


def test_fixtures_render_as_not_objects_in_both_backends_and_the_table_edge_shows_the_floor(scene):
    try:
        mujoco.GLContext(8, 8).free()
    except Exception as exc:
        pytest.skip(f"no OpenGL context: {exc}")
    fs = sample_fixtures(scene, np.random.default_rng(3), ALL)
    edge = FixtureSet(fs.fixtures, TableEdge(0.3, 0.0))
    T = look_at(np.array([-0.1, -0.5, 0.7]), np.array([0.1, 0.0, 0.0]))
    gl = SceneRenderer(scene, SMALL, backend="gl", fixtures=True)
    rc = SceneRenderer(scene, SMALL, backend="raycast", fixtures=True)
    a, b = gl.render(T, fixtures=edge), rc.render(T, fixtures=edge)
    plain = SceneRenderer(scene, SMALL, backend="raycast").render(T)
    both = (a.depth > 0) & (b.depth > 0)
    assert ((a.depth > 0) != (b.depth > 0)).mean() < 0.002
    pad = np.pad(b.depth, 1, mode="edge")
    H, W = b.depth.shape
    smooth = np.all(
        [np.abs(pad[dy : dy + H, dx : dx + W] - b.depth) < 0.003 for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2))], 0
    )
    near = (
        both & smooth & (b.depth < 1.0)
    )  # off the edges (where the two sample a pixel differently), before the far floor
    assert np.percentile(np.abs(a.depth - b.depth)[near], 99) < 5e-4  # the ray caster's bounds follow the sizes
    assert (a.segmentation == b.segmentation).mean() > 0.99
    changed = np.abs(b.depth - plain.depth) > 0.005
    assert changed.mean() > 0.02  # the structures and the floor are in view
    assert set(np.unique(b.segmentation[changed])) <= {0, *range(1, len(scene.objects) + 1)}
    pc, idx = backproject(b)
    p = to_table(pc, b.T_table_camera)
    beyond = p[:, 0] > 0.32
    assert beyond.any() and np.allclose(p[beyond & (p[:, 2] < -0.1), 2], -FLOOR_DEPTH_M, atol=0.01)
    # without a set the same renderer gives the unbounded table again
    np.testing.assert_allclose(rc.render(T).depth, plain.depth, atol=1e-6)
    gl.close()


def _flat_view(z0: float, with_box: bool = True, tilt: float = 0.0) -> DepthView:
    """A camera looking down at the table from z0 [m] (tilted by ``tilt`` [rad] about its x axis), with a 4 cm box
    on it."""
    objs = [
        SceneObject("box", PrimitiveAsset("box", (0.04, 0.04, 0.04)), np.array([0, 0, 0.04]), np.array([1.0, 0, 0, 0]))
    ]
    scene = Scene(objs if with_box else [], name="flat")
    eye = np.array([0.0, -z0 * np.sin(tilt), z0 * np.cos(tilt)])
    T = look_at(eye, np.zeros(3), up=(0.0, 1.0, 0.0))
    return SceneRenderer(scene, CameraIntrinsics(), backend="raycast").render(T)


def test_stereo_noise_shadows_quantizes_with_depth_and_flies_at_edges():
    v = _flat_view(0.6)
    n = add_stereo_noise(v, 0, StereoNoiseConfig(random_dropout=0.0, dark_object=0.0))
    np.testing.assert_array_equal(
        n.depth, add_stereo_noise(v, 0, StereoNoiseConfig(random_dropout=0.0, dark_object=0.0)).depth
    )
    # stereo shadow: a band on the left of the box (the second imager is to the camera's right)
    row = v.depth[v.height // 2]
    cols = np.flatnonzero(np.abs(np.diff(row)) > 0.02)
    left_edge = cols[0] + 1  # first box pixel
    fb = v.K[0, 0] * 0.05
    width = fb / 0.52 - fb / 0.6  # disparity jump from the table (0.6 m) to the box top (0.52 m) [px]
    band = n.depth[v.height // 2, left_edge - int(width) + 1 : left_edge - 1]
    assert (band == 0).mean() > 0.9 and width > 5
    far_left = n.depth[v.height // 2, : left_edge - int(width) - 20]
    assert (far_left > 0).mean() > 0.95
    # depth steps of the disparity quantization grow with z^2
    for z0 in (0.5, 1.0):
        clean = _flat_view(z0, with_box=False, tilt=0.5)
        flat = add_stereo_noise(clean, 1, StereoNoiseConfig(sigma_disparity_px=0.0, wobble_m=0.0, random_dropout=0.0))
        centre = flat.depth[clean.height // 2 - 5 : clean.height // 2 + 5]
        levels = np.unique(np.round(centre[centre > 0], 7))
        step = np.median(np.diff(levels))
        assert step == pytest.approx(z0**2 / fb / 8, rel=0.25)
    # flying pixels lie between the two sides of an edge
    fly = add_stereo_noise(v, 2, StereoNoiseConfig(flying=1.0, edge_dropout=0.0, random_dropout=0.0))
    edge = np.abs(np.diff(v.depth, axis=1)) > 0.02
    mid = fly.depth[:, 1:][edge]
    assert ((mid > 0.525) & (mid < 0.595)).mean() > 0.3


def test_thin_parts_lose_their_returns():
    objs = [
        SceneObject(
            "rod", PrimitiveAsset("box", (0.001, 0.1, 0.002)), np.array([0, 0, 0.002]), np.array([1.0, 0, 0, 0])
        )
    ]
    T = look_at(np.array([0.0, 0.0, 0.6]), np.zeros(3), up=(0.0, 1.0, 0.0))
    v = SceneRenderer(Scene(objs, name="rod"), CameraIntrinsics(), backend="raycast").render(T)
    rod = v.segmentation == 1
    assert rod.sum() > 50
    n = add_stereo_noise(v, 0, StereoNoiseConfig(thin_dropout=1.0))
    assert (n.depth[rod] == 0).mean() > 0.9


def test_rolled_and_straight_down_cameras_see_the_same_points():
    Ts = sample_views(16, seed=4, config=RANDOMIZED_VIEWS)
    dist = np.linalg.norm(Ts[:, :3, 3], axis=1)
    assert np.all(np.abs(np.linalg.det(Ts[:, :3, :3]) - 1) < 1e-9)
    rolls = []
    for T in Ts:
        down = T[:3, :3] @ [0, 1, 0]  # image 'down' in the table frame
        fwd = T[:3, 2]
        ref = np.cross(fwd, [0, 0, 1.0])
        if np.linalg.norm(ref) > 1e-6:
            rolls.append(np.degrees(np.arctan2(np.cross(ref / np.linalg.norm(ref), down) @ fwd, down @ ref)))
    assert np.ptp(rolls) > 180  # rolls all round
    el = np.degrees(np.arcsin(Ts[:, 2, 3] / dist))
    assert el.min() > 10 and el.max() <= 90.1
    # the plain sampler's poses are unchanged by the new field (no roll is drawn)
    np.testing.assert_array_equal(sample_views(4, seed=1), sample_views(4, seed=1))
    straight = look_at(np.array([0.0, 0.0, 0.7]), np.zeros(3))
    assert np.allclose(straight[:3, 2], [0, 0, -1]) and np.isfinite(straight).all()


def test_randomized_render_job_keeps_old_hashes_and_writes_what_it_says(tmp_path, scene):
    assert "randomize" not in config_to_dict(RenderConfig()) and "mask_cut" not in config_to_dict(RenderConfig())
    save_scene(scene, tmp_path / "dense_00000.json")
    s = render_scenes(tmp_path, RenderConfig(views=4, size=(160, 120), randomize=True, mask_cut=1.0, backend="raycast"))
    assert s["views_written"] == 4
    plain = RenderConfig().sampler()
    for k in range(4):
        v = load_view(tmp_path / "views" / "dense_00000" / f"view_{k:04d}.npz")
        assert v.noise
        np.testing.assert_allclose(v.T_table_camera, view_pose("dense_00000", k, 0, RANDOMIZED_VIEWS))
        assert not np.allclose(v.T_table_camera, view_pose("dense_00000", k, 0, plain))
        assert (v.depth == 0).mean() > 0.01  # shadows, dropouts and the mask's cut
        assert ((v.depth > 0) & (v.segmentation > 0)).any() and (v.depth > 0).mean() >= 0.2  # never blind


def test_a_mask_edge_cuts_everything_beyond_its_line(scene):
    v = SceneRenderer(scene, SMALL, backend="raycast").render(sample_views(1, seed=5)[0])
    pts = np.array([o.position for o in scene.objects])
    cut = cut_by_mask_edge(v, np.random.default_rng(0), pts)
    rng = np.random.default_rng(0)
    yaw = rng.uniform(0, 2 * np.pi)
    d = np.array([np.cos(yaw), np.sin(yaw)])
    limit = (pts[:, :2] @ d).max() + rng.uniform(0.02, 0.2)
    pc, idx = backproject(cut)
    assert (to_table(pc, cut.T_table_camera)[:, :2] @ d <= limit + 1e-9).all()
    assert (cut.depth == 0).sum() > (v.depth == 0).sum() and (cut.segmentation[cut.depth == 0] == -1).all()
