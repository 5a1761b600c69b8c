"""Real-camera inputs (cadgrasp.camera): files -> Observation, the table-plane fit, and every input error."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cadgrasp.camera import (
    CameraSpec,
    PlaneFitConfig,
    WorkspaceConfig,
    fit_table_plane,
    load_camera_json,
    load_cloud,
    load_color,
    load_depth,
    load_mask,
    observation_from_cloud,
    observation_from_depth,
    read_ply_points,
    save_camera_json,
    write_ply_points,
)
from cadgrasp.errors import CadGraspError, ConfigError, FormatError, InputError
from cadgrasp.objects import get_object_set
from cadgrasp.rendering import CameraIntrinsics, SceneRenderer, backproject, look_at
from cadgrasp.rendering.pointcloud import to_table
from cadgrasp.scenes.generate import generate_scene

SMALL = CameraIntrinsics().resized(160, 120)


@pytest.fixture(scope="module")
def rendered():
    """A view of a generated primitives scene at the project's default camera (resized), and its own cloud."""
    scene = generate_scene(get_object_set("primitives"), "dense", 21)
    r = SceneRenderer(scene, SMALL, backend="auto")
    T = look_at(np.array([0.32, -0.42, 0.48]), np.array([0.0, 0.02, 0.0]))
    view = r.render(T)
    rgb = r.render_rgb(T)
    r.close()
    pc, idx = backproject(view)
    return view, to_table(pc, T), idx, rgb


def _write_depth_png(view, path):
    mm = np.round(view.depth / 0.001).astype(np.uint16)  # 16-bit PNG at depth_scale 0.001 (RealSense z16)
    Image.fromarray(mm).save(path)
    return path


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def _one_line(exc_info):
    assert "\n" not in str(exc_info.value)
    return str(exc_info.value)


def test_depth_png_and_camera_json_with_pose(tmp_path, rendered):
    view, pt_true, idx_true, _ = rendered
    _write_depth_png(view, tmp_path / "depth.png")
    minimal = {"depth_scale": 0.001, "K": view.K.tolist(), "T_table_camera": view.T_table_camera.tolist()}
    (tmp_path / "cam.json").write_text(json.dumps(minimal))  # the three keys only, as other tools write them
    cam = load_camera_json(tmp_path / "cam.json")
    assert cam.width is None and cam.depth_scale == 0.001
    np.testing.assert_array_equal(cam.T_table_camera, view.T_table_camera)
    depth = load_depth(tmp_path / "depth.png", cam.depth_scale)
    assert depth.dtype == np.float32 and depth.shape == view.depth.shape
    ci = observation_from_depth(depth, cam, source="depth.png")
    obs = ci.observation
    assert ci.table.source == "given" and ci.table.inlier_fraction > 0.5
    np.testing.assert_array_equal(obs.T_table_camera, view.T_table_camera)
    assert obs.points_table.dtype == np.float32 and obs.pixel_index.dtype == np.int64
    assert ci.image_hw == obs.image_hw == (SMALL.height, SMALL.width)
    # every kept point is the renderer's own point of the same pixel, within the 1 mm depth quantization
    where = {int(i): k for k, i in enumerate(idx_true)}
    j = np.array([where[int(i)] for i in obs.pixel_index])
    assert np.abs(obs.points_table - pt_true[j]).max() < 1e-3
    # the counts add up and explain every dropped pixel
    c = ci.counts
    assert c["kept"] == len(obs) and c["input"] == view.depth.size
    assert c["input"] == c["kept"] + c["no_depth"] + c["too_far"] + c["below_table"]
    assert c["no_depth"] == int((view.depth <= 0).sum())
    assert np.all(obs.points_table[:, 2] >= -0.01)
    assert np.all(np.linalg.norm(obs.points_table[:, :2], axis=1) <= 1.0)
    # the view holds the kept pixels only
    assert np.count_nonzero(ci.view.depth) == len(obs)
    json.dumps(ci.summary())


def test_depth_with_intrinsics_only_fits_the_table(tmp_path, rendered):
    view, pt_true, idx_true, rgb = rendered
    _write_depth_png(view, tmp_path / "depth.png")
    K = view.K
    (tmp_path / "cam.json").write_text(
        json.dumps({"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": 160, "height": 120})
    )
    cam = load_camera_json(tmp_path / "cam.json")
    assert cam.T_table_camera is None and (cam.width, cam.height) == (160, 120)
    color = None
    if rgb is not None:
        Image.fromarray(rgb).save(tmp_path / "rgb.png")
        color = load_color(tmp_path / "rgb.png")
    ci = observation_from_depth(load_depth(tmp_path / "depth.png", cam.depth_scale), cam, color=color)
    T_fit, T_true = ci.table.T_table_camera, view.T_table_camera
    assert ci.table.source == "fitted"
    assert _angle_deg(T_fit[2, :3], T_true[2, :3]) < 1.0  # table normal in the camera frame
    assert abs(T_fit[2, 3] - T_true[2, 3]) < 0.005  # camera height over the table [m]
    np.testing.assert_allclose(T_fit[:3, :3].T @ T_fit[:3, :3], np.eye(3), atol=1e-9)
    assert ci.table.rms_m < 0.002
    # heights above the fitted table agree with the true ones
    where = {int(i): k for k, i in enumerate(idx_true)}
    j = np.array([where[int(i)] for i in ci.observation.pixel_index])
    assert np.abs(ci.observation.points_table[:, 2] - pt_true[j, 2]).max() < 0.006
    if color is not None:
        assert ci.color.shape == (120, 160, 3)
    # deterministic
    again = observation_from_depth(load_depth(tmp_path / "depth.png", cam.depth_scale), cam)
    np.testing.assert_array_equal(again.table.T_table_camera, T_fit)


def test_mask_and_npy_depth(tmp_path, rendered):
    view, *_ = rendered
    np.save(tmp_path / "d.npy", view.depth)  # float metres: depth_scale ignored
    d = load_depth(tmp_path / "d.npy", 0.001)
    np.testing.assert_allclose(d, view.depth, atol=1e-7)
    np.save(tmp_path / "mm.npy", np.round(view.depth * 1000).astype(np.uint16))  # integer units x depth_scale
    assert np.abs(load_depth(tmp_path / "mm.npy", 0.001) - view.depth).max() < 6e-4
    nan = view.depth.copy()
    nan[:10] = np.nan
    nan[10:12] = np.inf
    np.save(tmp_path / "nan.npy", nan)
    assert np.all(load_depth(tmp_path / "nan.npy", 0.001)[:12] == 0)  # no measurement
    m = np.zeros(view.depth.shape, dtype=np.uint8)
    m[20:100, 30:130] = 255
    Image.fromarray(m).save(tmp_path / "mask.png")
    mask = load_mask(tmp_path / "mask.png", view.depth.shape)
    assert mask.dtype == bool and mask.sum() == 80 * 100
    ci = observation_from_depth(d, CameraSpec(view.K, T_table_camera=view.T_table_camera), mask=mask)
    v, u = np.divmod(ci.observation.pixel_index, 160)
    assert np.all((v >= 20) & (v < 100) & (u >= 30) & (u < 130))
    assert ci.counts["masked"] == int(((view.depth > 0) & ~mask).sum())


def test_camera_json_round_trip_and_schema_errors(tmp_path):
    spec = CameraSpec(SMALL.K, 160, 120, 0.00025, look_at(np.array([0.0, -0.5, 0.5]), np.zeros(3)))
    back = load_camera_json(save_camera_json(spec, tmp_path / "c.json"))
    np.testing.assert_allclose(back.K, spec.K)
    np.testing.assert_allclose(back.T_table_camera, spec.T_table_camera)
    assert (back.width, back.height, back.depth_scale) == (160, 120, 0.00025)
    good = spec.to_json()
    cases = {
        "focal": ({**good, "K": [[0, 0, 80], [0, 150, 60], [0, 0, 1]]}, "positive"),
        "neg_fx": ({"fx": -5.0, "fy": 100.0, "cx": 1.0, "cy": 1.0}, "positive"),
        "typo": ({**good, "depth-scale": 0.001}, "unknown keys"),
        "both_K": ({**good, "fx": 100.0}, "either"),
        "no_K": ({"depth_scale": 0.001}, "no intrinsics"),
        "scale": ({**good, "depth_scale": 1000}, "depth_scale"),
        "pose_shape": ({**good, "T_table_camera": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "4x4"),
        "pose_rot": ({**good, "T_table_camera": np.diag([2.0, 1, 1, 1]).tolist()}, "orthonormal"),
        "half_size": ({k: v for k, v in good.items() if k != "height"}, "both"),
    }
    T_mm = np.eye(4)
    T_mm[:3, 3] = [0, -500, 500]
    cases["pose_mm"] = ({**good, "T_table_camera": T_mm.tolist()}, "millimetres")
    for name, (obj, match) in cases.items():
        (tmp_path / f"{name}.json").write_text(json.dumps(obj))
        with pytest.raises(CadGraspError, match=match) as e:
            load_camera_json(tmp_path / f"{name}.json")
        _one_line(e)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(FormatError, match="not valid JSON"):
        load_camera_json(tmp_path / "bad.json")
    with pytest.raises(InputError, match="does not exist"):
        load_camera_json(tmp_path / "missing.json")


def test_depth_file_errors(tmp_path, rendered):
    view, *_ = rendered
    mm = np.round(view.depth * 1000).astype(np.uint16)
    Image.fromarray(mm).save(tmp_path / "depth.png")
    with pytest.raises(InputError, match="set depth_scale 0.001") as e:  # millimetres read as metres
        load_depth(tmp_path / "depth.png", 1.0)
    _one_line(e)
    np.save(tmp_path / "mmf.npy", view.depth * 1000)
    with pytest.raises(InputError, match="divide by 1000"):
        load_depth(tmp_path / "mmf.npy", 0.001)
    Image.fromarray(np.zeros_like(mm)).save(tmp_path / "empty.png")
    with pytest.raises(InputError, match="no valid pixel"):
        load_depth(tmp_path / "empty.png", 0.001)
    np.save(tmp_path / "allnan.npy", np.full((4, 5), np.nan, np.float32))
    with pytest.raises(InputError, match="no valid pixel"):
        load_depth(tmp_path / "allnan.npy", 0.001)
    np.save(tmp_path / "cube.npy", np.ones((2, 3, 4), np.float32))
    with pytest.raises(InputError, match="shape"):
        load_depth(tmp_path / "cube.npy", 0.001)
    Image.fromarray((mm // 256).astype(np.uint8)).convert("RGB").save(tmp_path / "rgb.png")
    with pytest.raises(FormatError, match="16-bit"):
        load_depth(tmp_path / "rgb.png", 0.001)
    (tmp_path / "corrupt.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)
    with pytest.raises(FormatError, match="corrupt") as e:
        load_depth(tmp_path / "corrupt.png", 0.001)
    _one_line(e)
    (tmp_path / "d.tiff").write_bytes(b"x")
    with pytest.raises(InputError, match="unknown file extension"):
        load_depth(tmp_path / "d.tiff", 0.001)
    with pytest.raises(InputError, match="does not exist"):
        load_depth(tmp_path / "nope.png", 0.001)
    # in memory: all-NaN, wrong shape, size that contradicts the camera JSON, colour not registered
    cam = CameraSpec(view.K, T_table_camera=view.T_table_camera)
    with pytest.raises(InputError, match="no valid pixel"):
        observation_from_depth(np.full((120, 160), np.nan), cam)
    with pytest.raises(InputError, match="shape"):
        observation_from_depth(np.zeros((120, 160, 3)), cam)
    with pytest.raises(InputError, match="160x120"):
        observation_from_depth(view.depth, CameraSpec(view.K, 320, 240))
    with pytest.raises(InputError, match="colour image"):
        observation_from_depth(view.depth, cam, color=np.zeros((10, 10, 3), np.uint8))


def test_mask_errors(tmp_path):
    Image.fromarray(np.full((60, 80), 255, np.uint8)).save(tmp_path / "m.png")
    with pytest.raises(InputError, match="80x60 px but the depth image is 160x120") as e:
        load_mask(tmp_path / "m.png", (120, 160))
    _one_line(e)
    Image.fromarray(np.zeros((120, 160), np.uint8)).save(tmp_path / "zero.png")
    with pytest.raises(InputError, match="keeps no pixel"):
        load_mask(tmp_path / "zero.png", (120, 160))
    with pytest.raises(InputError, match="depth image's resolution"):
        observation_from_depth(np.ones((120, 160)), CameraSpec(SMALL.K), mask=np.ones((60, 80), bool))
    (tmp_path / "m.gif").write_bytes(b"GIF89a")
    with pytest.raises(InputError, match="unknown file extension"):
        load_mask(tmp_path / "m.gif", (120, 160))
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(FormatError, match="cannot be read"):
        load_mask(tmp_path / "bad.png", (120, 160))


def test_ply_ascii_and_binary_round_trip(tmp_path):
    pts = np.random.default_rng(0).uniform(-0.3, 0.3, (257, 3)).astype(np.float32)
    for binary in (True, False):
        p = write_ply_points(pts, tmp_path / f"c{binary}.ply", binary=binary)
        np.testing.assert_allclose(load_cloud(p), pts, atol=1e-6)
    # other writers: extra vertex properties (normals, colour), a face element after the vertices, big endian
    dt = np.dtype([("nx", "<f4"), ("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("alpha", "u1")])
    rec = np.zeros(len(pts), dt)
    rec["x"], rec["y"], rec["z"], rec["red"] = pts[:, 0], pts[:, 1], pts[:, 2], 200
    hdr = (
        "ply\nformat binary_little_endian 1.0\ncomment from a scanner\nelement vertex 257\nproperty float nx\n"
        "property double x\nproperty double y\nproperty double z\nproperty uchar red\nproperty uchar alpha\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    face = np.array([3], "u1").tobytes() + np.array([0, 1, 2], "<i4").tobytes()
    (tmp_path / "rich.ply").write_bytes(hdr.encode() + rec.tobytes() + face)
    np.testing.assert_allclose(read_ply_points(tmp_path / "rich.ply"), pts, atol=1e-7)
    be = hdr.replace("binary_little_endian", "binary_big_endian").replace("element face 1\n", "element face 0\n")
    (tmp_path / "be.ply").write_bytes(be.encode() + rec.astype(dt.newbyteorder(">")).tobytes())
    np.testing.assert_allclose(read_ply_points(tmp_path / "be.ply"), pts, atol=1e-7)
    lines = "\n".join(f"0.5 {x} {y} {z} 200 255" for x, y, z in pts.tolist())
    asc = hdr.replace("binary_little_endian", "ascii").replace("double", "float")
    (tmp_path / "rich_ascii.ply").write_text(asc + lines + "\n3 0 1 2\n")
    np.testing.assert_allclose(read_ply_points(tmp_path / "rich_ascii.ply"), pts, atol=1e-6)
    np.save(tmp_path / "c.npy", pts.astype(np.float64))
    np.testing.assert_allclose(load_cloud(tmp_path / "c.npy"), pts)


def test_cloud_file_errors(tmp_path):
    pts = np.random.default_rng(1).uniform(-0.3, 0.3, (50, 3)).astype(np.float32)
    good = write_ply_points(pts, tmp_path / "c.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(good[:-30])
    with pytest.raises(FormatError, match="truncated") as e:
        load_cloud(tmp_path / "cut.ply")
    _one_line(e)
    (tmp_path / "junk.ply").write_bytes(b"hello world")
    with pytest.raises(FormatError, match="not a PLY"):
        load_cloud(tmp_path / "junk.ply")
    (tmp_path / "nohdr.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\n")
    with pytest.raises(FormatError, match="end_header"):
        load_cloud(tmp_path / "nohdr.ply")
    bad_ascii = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
    (tmp_path / "ragged.ply").write_text(bad_ascii + "end_header\n1 2 3\n1 two 3\n")
    with pytest.raises(FormatError, match="corrupt ascii"):
        load_cloud(tmp_path / "ragged.ply")
    nox = bad_ascii.replace("property float x\n", "property float w\n")
    (tmp_path / "nox.ply").write_text(nox + "end_header\n1 2 3\n1 2 3\n")
    with pytest.raises(FormatError, match="not x, y and z"):
        load_cloud(tmp_path / "nox.ply")
    np.save(tmp_path / "empty.npy", np.zeros((0, 3)))
    with pytest.raises(InputError, match="empty"):
        load_cloud(tmp_path / "empty.npy")
    np.save(tmp_path / "xyzrgb.npy", np.zeros((5, 6)))
    with pytest.raises(InputError, match=r"points\[:, :3\]"):
        load_cloud(tmp_path / "xyzrgb.npy")
    (tmp_path / "c.pcd").write_text("x")
    with pytest.raises(InputError, match="unknown file extension"):
        load_cloud(tmp_path / "c.pcd")
    (tmp_path / "bad.npy").write_bytes(b"garbage")
    with pytest.raises(FormatError, match="cannot be read"):
        load_cloud(tmp_path / "bad.npy")
    # in memory
    with pytest.raises(InputError, match="empty"):
        observation_from_cloud(np.zeros((0, 3)))
    with pytest.raises(InputError, match="NaN"):
        observation_from_cloud(np.full((10, 3), np.nan))
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        observation_from_cloud(np.zeros((10, 2)))
    with pytest.raises(InputError, match="millimetres"):
        observation_from_cloud(pts * 1000 + [0, 0, 800])
    with pytest.raises(InputError, match="'camera' or 'table'"):
        observation_from_cloud(pts, frame="world")
    with pytest.raises(InputError, match="positive"):
        observation_from_cloud(pts + [0, 0, 1], K=np.diag([-1.0, 1.0, 1.0]))


def _plane_basis(n):
    a = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    return a, np.cross(n, a)


def _synthetic_table(rng, n_true, d_true, n_plane=4000, noise=0.002, n_out=800, boxes=3):
    """Camera-frame cloud: a noisy plane n.p + d = 0 (camera on the positive side), boxes on it, outliers."""
    a, b = _plane_basis(n_true)
    foot = -d_true * n_true  # the point of the plane nearest the camera
    ahead = np.array([0, 0, 1.0]) - n_true * n_true[2]  # along the plane, away from the camera
    centre = foot + 0.3 * ahead / np.linalg.norm(ahead)
    s, t = rng.uniform(-0.4, 0.4, (2, n_plane))
    plane = centre + s[:, None] * a + t[:, None] * b + rng.normal(0, noise, n_plane)[:, None] * n_true
    parts = [plane]
    for _ in range(boxes):  # box tops and sides, standing on the plane
        c = centre + rng.uniform(-0.25, 0.25) * a + rng.uniform(-0.25, 0.25) * b
        h = rng.uniform(0.04, 0.12)
        u, w, z = rng.uniform(-0.03, 0.03, (3, 300))
        parts.append(c + u[:, None] * a + w[:, None] * b + h * n_true)  # top
        parts.append(c + u[:, None] * a + 0.03 * b + ((z + 0.03) / 0.06 * h)[:, None] * n_true)  # one side
    parts.append(centre + rng.uniform(-0.6, 0.6, (n_out, 3)))  # clutter in the air and below
    return np.concatenate(parts), n_plane


def test_plane_fit_matches_least_squares_reference_and_orientation():
    rng = np.random.default_rng(3)
    n_true = np.array([0.05, -0.72, -0.69])
    n_true /= np.linalg.norm(n_true)
    d_true = 0.62  # camera 0.62 m above the table
    pts, n_plane = _synthetic_table(rng, n_true, d_true)
    perm = rng.permutation(len(pts))
    tp = fit_table_plane(pts[perm], PlaneFitConfig(seed=5))
    # independent reference: ordinary least squares y = alpha x + beta z + gamma on the true plane points
    P = pts[:n_plane]
    A = np.c_[P[:, 0], P[:, 2], np.ones(n_plane)]
    (alpha, beta, gamma), *_ = np.linalg.lstsq(A, P[:, 1], rcond=None)
    n_ref = np.array([alpha, -1.0, beta])
    d_ref = gamma / np.linalg.norm(n_ref)
    n_ref /= np.linalg.norm(n_ref)
    if d_ref < 0:
        n_ref, d_ref = -n_ref, -d_ref
    assert _angle_deg(tp.normal_camera, n_ref) < 0.2
    assert abs(tp.camera_height_m - d_ref) < 0.001
    assert _angle_deg(tp.normal_camera, n_true) < 0.5
    assert tp.rms_m < 0.003 and tp.n_inliers >= 0.9 * n_plane
    # orientation: the camera (cloud origin) is above the table, z up; the boxes stand above it
    T = tp.T_table_camera
    assert T[2, 3] > 0 and tp.normal_camera @ np.zeros(3) + tp.camera_height_m > 0
    z = pts[n_plane : n_plane + 1800] @ T[2, :3] + T[2, 3]
    assert np.median(z) > 0.02
    # the table frame: x is the camera's x projected on the table, origin at the inlier centroid's projection
    x_cam = np.linalg.inv(T)[:3, 0]
    proj = np.array([1.0, 0, 0]) - n_true[0] * n_true
    assert _angle_deg(x_cam, proj) < 1.0
    origin = np.linalg.inv(T)[:3, 3]
    assert abs(origin @ tp.normal_camera + tp.camera_height_m) < 1e-9
    # the same oriented plane from another point order and seed
    tp2 = fit_table_plane(pts[::-1], PlaneFitConfig(seed=11))
    assert _angle_deg(tp2.normal_camera, tp.normal_camera) < 0.2
    # deterministic in the seed
    np.testing.assert_array_equal(fit_table_plane(pts[perm], PlaneFitConfig(seed=5)).T_table_camera, T)


def test_plane_fit_prefers_the_table_over_a_dominant_wall():
    """A camera looking down at 40 deg at a small table in front of a large wall: the wall holds most points."""
    rng = np.random.default_rng(4)
    T_table_camera = look_at(np.array([0.0, -0.6, 0.5]), np.array([0.0, 0.0, 0.0]))
    table = np.c_[rng.uniform(-0.3, 0.3, (1500, 2)) + [0, 0.0], np.zeros(1500)]
    wall = np.c_[rng.uniform(-0.8, 0.8, 4000), np.full(4000, 0.3), rng.uniform(0, 0.9, 4000)]
    table = table[table[:, 1] < 0.3]
    objects = np.c_[rng.uniform(-0.05, 0.05, (300, 2)), rng.uniform(0.0, 0.1, 300)]
    world = np.concatenate([table, wall, objects]) + rng.normal(0, 0.001, (len(table) + 4300, 3))
    T_camera_table = np.linalg.inv(T_table_camera)
    pts = world @ T_camera_table[:3, :3].T + T_camera_table[:3, 3]
    tp = fit_table_plane(pts)
    assert _angle_deg(tp.normal_camera, T_table_camera[2, :3]) < 1.0
    assert abs(tp.camera_height_m - 0.5) < 0.005
    # the wall is the largest plane: searching one plane only finds it, and the fit refuses rather than use it
    with pytest.raises(InputError, match="face image-down") as e:
        fit_table_plane(pts, PlaneFitConfig(max_planes=1))
    assert "T_table_camera" in _one_line(e)


def test_no_plane_is_refused():
    pts = np.random.default_rng(5).uniform(-0.5, 0.5, (3000, 3)) + [0, 0, 1.0]
    with pytest.raises(InputError, match="no table plane found") as e:
        fit_table_plane(pts, PlaneFitConfig(min_inlier_fraction=0.3))
    msg = _one_line(e)
    assert "T_table_camera" in msg and "mask" in msg
    with pytest.raises(InputError, match="no table plane found"):
        observation_from_cloud(pts, plane=PlaneFitConfig(min_inlier_fraction=0.3))
    with pytest.raises(ConfigError, match="min_inlier_fraction"):
        PlaneFitConfig(min_inlier_fraction=0.0)
    with pytest.raises(ConfigError, match="iterations"):
        PlaneFitConfig(iterations=0)
    with pytest.raises(ConfigError, match="radius_m"):
        WorkspaceConfig(radius_m=-1.0)


def test_cloud_gets_a_pixel_grid(rendered):
    view, pt_true, idx_true, _ = rendered
    T = view.T_table_camera
    pc = to_table(pt_true, np.linalg.inv(T))  # the renderer's cloud in the camera frame
    ci = observation_from_cloud(pc, "camera", T_table_camera=T, K=view.K, image_size=(160, 120))
    obs = ci.observation
    assert ci.view.backend == "cloud" and ci.image_hw == obs.image_hw == (120, 160)
    # projecting a back-projected pixel lands on that pixel: every kept point keeps its pixel
    where = {int(i): k for k, i in enumerate(idx_true)}
    j = np.array([where[int(i)] for i in obs.pixel_index])
    np.testing.assert_allclose(obs.points_table, pt_true[j], atol=1e-5)
    assert ci.counts["occluded"] == 0 and ci.counts["outside_image"] == 0
    # a second, farther copy of some points: one point per pixel, the nearest kept
    extra = pc[:500] * 1.02
    ci2 = observation_from_cloud(np.concatenate([pc, extra]), "camera", T, view.K, (160, 120))
    assert ci2.counts["occluded"] >= 400 and len(np.unique(ci2.observation.pixel_index)) == len(ci2.observation)
    assert (
        ci2.counts["kept"]
        + sum(ci2.counts[k] for k in ("occluded", "outside_image", "below_table", "too_far", "non_finite"))
        == ci2.counts["input"]
    )
    # no K: the project's default camera, 640 x 480
    ci3 = observation_from_cloud(pc, T_table_camera=T)
    assert ci3.image_hw == (480, 640) and ci3.observation.pixel_index.max() < 480 * 640
    # a table-frame cloud without a camera pose: a virtual camera above the table sees every point
    ci4 = observation_from_cloud(pt_true[pt_true[:, 2] > -0.01], frame="table")
    assert ci4.table.source == "given" and ci4.observation.T_table_camera[2, 3] > 0.2
    assert ci4.counts["outside_image"] == 0 and ci4.counts["kept"] > 0.5 * len(pt_true)
    np.testing.assert_allclose(
        ci4.observation.points_camera[:, 2], ci4.view.depth.reshape(-1)[ci4.observation.pixel_index], atol=1e-5
    )
    # a camera-frame cloud without a pose: the fitted table, within 1 deg and 5 mm
    ci5 = observation_from_cloud(pc)
    assert _angle_deg(ci5.table.normal_camera, T[2, :3]) < 1.0 and abs(ci5.table.camera_height_m - T[2, 3]) < 0.005


def test_docs_camera_json_example_loads(tmp_path):
    """The example in docs/formats.md "Camera JSON for predict" is a valid camera JSON."""
    doc = (Path(__file__).resolve().parents[1] / "docs" / "formats.md").read_text()
    section = doc.split("## Camera JSON for predict", 1)[1].split("\n## ", 1)[0]
    example = re.search(r"```json\n(.*?)```", section, re.S).group(1)
    (tmp_path / "c.json").write_text(example)
    cam = load_camera_json(tmp_path / "c.json")
    assert (cam.width, cam.height, cam.depth_scale) == (640, 480, 0.001)
    np.testing.assert_allclose(cam.K, CameraIntrinsics().K)
    assert cam.T_table_camera[2, 3] > 0


def test_plane_fit_finds_the_table_of_a_rolled_camera():
    """A camera rolled about its optical axis (any angle): the table is the plane the boxes stand on."""
    rng = np.random.default_rng(6)
    n_true = np.array([0.05, -0.72, -0.69])
    n_true /= np.linalg.norm(n_true)
    pts, n_plane = _synthetic_table(rng, n_true, 0.46, n_out=0)
    for roll_deg in (90.0, 150.0, 180.0, 270.0):
        c, s = np.cos(np.deg2rad(roll_deg)), np.sin(np.deg2rad(roll_deg))
        R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])  # about the optical axis z
        tp = fit_table_plane(pts @ R.T)
        assert _angle_deg(tp.normal_camera, R @ n_true) < 0.5, roll_deg
        assert abs(tp.camera_height_m - 0.46) < 0.003
        # rolled a quarter turn the table's normal is image-sideways (the upright rule); beyond, image-down
        assert ("rolled" in tp.source) == (roll_deg in (150.0, 180.0)), (roll_deg, tp.source)
