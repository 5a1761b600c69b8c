"""DexGraspNet 2.0 graspness / objectness labels (cadgrasp.data.graspness)."""

import dataclasses
import shutil

import numpy as np
import pytest

from cadgrasp.data.graspness import (
    GraspnessConfig,
    SceneGraspness,
    compute_dataset_graspness,
    labels_for_observation,
    object_graspness,
    scene_graspness,
)
from cadgrasp.errors import CadGraspError, FormatError
from cadgrasp.formats import save_grasps
from cadgrasp.formats.graspness import load_graspness, save_graspness
from cadgrasp.formats.views import save_view
from cadgrasp.rendering import CameraIntrinsics, CloudConfig, SceneRenderer, look_at, view_to_observation

SMALL = CameraIntrinsics().resized(160, 120)
EYES = ([0.35, -0.2, 0.45], [-0.3, 0.25, 0.4])


@pytest.fixture(scope="module")
def box_views(box_scene):
    r = SceneRenderer(box_scene, SMALL, backend="raycast")
    views = [r.render(look_at(np.array(eye), np.array([0.0, 0.0, 0.05])), view_index=k) for k, eye in enumerate(EYES)]
    r.close()
    return views


@pytest.fixture(scope="module")
def box_graspness(box_scene, box_grasps):
    return SceneGraspness(box_scene, box_grasps["leap"])


def test_sum_rule_matches_a_hand_computed_value():
    x = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
    b = np.array([[0.0, 0.0, 0.0], [0.0, 0.02, 0.0]])
    # x0: 10^0 + 10^(-150 * 0.02) = 1 + 1e-3; x1: 10^(-1.5) + 10^(-150 * sqrt(0.01^2 + 0.02^2))
    want = [1.001, 10**-1.5 + 10 ** (-150 * np.sqrt(5e-4))]
    np.testing.assert_allclose(object_graspness(x, b), want, rtol=1e-12)
    np.testing.assert_allclose(object_graspness(x, b, chunk=1), want, rtol=1e-12)  # one grasp per block
    assert object_graspness(x, np.zeros((0, 3))).tolist() == [0.0, 0.0]


def test_graspness_peaks_at_the_grasp_point_and_decays():
    d = np.array([0.0, 0.005, 0.01, 0.02, 0.05])
    g = object_graspness(np.stack([d, np.zeros(5), np.zeros(5)], 1), np.zeros((1, 3)))
    assert g[0] == 1.0 and np.all(np.diff(g) < 0)
    assert g[2] == pytest.approx(0.0316, abs=1e-4)  # 1 cm -> 10^-1.5
    assert g[3] == pytest.approx(1e-3)


def test_scene_surface_samples_are_seeded_and_on_the_box(box_scene, box_graspness):
    (s,) = box_graspness.surfaces
    assert s.shape == (1000, 3)
    # box half-extents 2.5 x 2.5 x 5 cm centred at z = 5 cm: every sample lies on a face
    on_face = np.isclose(np.abs(s[:, :2]), 0.025).any(1) | np.isclose(s[:, 2], 0.0) | np.isclose(s[:, 2], 0.1)
    assert on_face.all()
    again = SceneGraspness(box_scene, None)
    np.testing.assert_array_equal(again.surfaces[0], s)
    assert not np.array_equal(SceneGraspness(box_scene, None, GraspnessConfig(seed=1)).surfaces[0], s)


def test_table_is_zero_and_objectness_is_the_segmentation(box_scene, box_grasps, box_views):
    labels = scene_graspness(box_scene, box_grasps["leap"], box_views)
    for v, lab in zip(box_views, labels):
        assert lab.graspness.shape == v.depth.shape and lab.graspness.dtype == np.float32
        np.testing.assert_array_equal(lab.objectness, v.segmentation > 0)
        assert (lab.graspness[v.segmentation <= 0] == 0).all()
        assert (v.segmentation == 0).any() and lab.objectness.any()
        assert lab.num_grasps == 1 and lab.surface_seed == 0


def test_positive_graspness_at_the_grasp_points_pixel(box_graspness, box_views):
    (b,) = box_graspness.grasp_points  # computed from the palm axis: the grasp file has no 'point'
    assert b[2] == pytest.approx(0.1)  # a top grasp: its point is on the box's top face
    v = box_views[0]
    g, _ = box_graspness.label_view(v)
    p = np.linalg.inv(v.T_table_camera) @ np.r_[b, 1.0]
    u, w = (v.K @ p[:3] / p[2])[:2].round().astype(int)
    assert g[w - 1 : w + 2, u - 1 : u + 2].max() > 0.3
    # and it decays: far from the point (> 3 cm on the box) the labels are near 0
    far = (box_graspness.values[0] < 1e-4).mean()
    assert far > 0.5


def test_no_grasps_gives_zero_graspness_but_objectness(box_scene, box_views):
    (lab,) = scene_graspness(box_scene, None, box_views[:1])
    assert lab.num_grasps == 0 and (lab.graspness == 0).all() and lab.objectness.any()


def test_labels_for_observation_match_pixel_lookup(box_scene, box_grasps, box_views):
    v = box_views[0]
    (lab,) = scene_graspness(box_scene, box_grasps["leap"], [v])
    obs = view_to_observation(v, CloudConfig(n_points=2000), seed=0)
    g, o = labels_for_observation(obs, lab)
    vv, uu = np.divmod(obs.pixel_index, v.width)
    np.testing.assert_array_equal(g, lab.graspness[vv, uu])
    np.testing.assert_array_equal(o, v.segmentation[vv, uu] > 0)
    assert (g > 0).any()
    with pytest.raises(CadGraspError, match="no pixel_index"):
        labels_for_observation(dataclasses.replace(obs, pixel_index=None), lab)
    with pytest.raises(CadGraspError, match="another view"):
        labels_for_observation(dataclasses.replace(obs, labels=np.zeros(len(obs), np.int16)), lab)


def test_label_file_roundtrip_and_corrupt_files(tmp_path, box_scene, box_grasps, box_views):
    (lab,) = scene_graspness(box_scene, box_grasps["leap"], box_views[:1])
    p = tmp_path / "graspness" / "box_scene" / "view_0000.npz"
    save_graspness(p, lab)
    back = load_graspness(p)
    np.testing.assert_array_equal(back.graspness, lab.graspness)
    np.testing.assert_array_equal(back.objectness, lab.objectness)
    assert (back.num_grasps, back.surface_seed, back.surface_points) == (1, 0, 1000)
    p.write_bytes(p.read_bytes()[:100])
    with pytest.raises(FormatError, match="view_0000.npz.*corrupt"):
        load_graspness(p)
    q = tmp_path / "old.npz"
    np.savez(q, format=np.array("cadgrasp.graspness"), version=np.array(0), graspness=lab.graspness)
    with pytest.raises(FormatError, match="old.npz.*version 0.*regenerate"):
        load_graspness(q)
    bad = dataclasses.replace(lab, graspness=np.where(lab.objectness, lab.graspness, 1.0).astype(np.float32))
    save_graspness(q, bad)
    with pytest.raises(FormatError, match="non-object pixels.*rerun"):
        load_graspness(q)


def test_dataset_labels_are_resumable(tmp_path, box_scene, box_grasps, box_views, box_graspness):
    from cadgrasp.examples import BOX_SCENE

    for stem in ("box_scene", "no_grasps"):
        shutil.copy(BOX_SCENE, tmp_path / f"{stem}.json")
        for v in box_views:
            save_view(v, tmp_path / "views" / stem / f"view_{v.view_index:04d}.npz")
    grasps = dataclasses.replace(box_grasps["leap"], point=box_graspness.grasp_points.copy())
    save_grasps(grasps, tmp_path / "grasps" / "box_scene.npz")

    s1 = compute_dataset_graspness(tmp_path)
    assert (s1["views_labelled"], s1["views_skipped"], s1["scenes_without_grasps"]) == (4, 0, 1)
    assert s1["grasps_used"] == 1 and 0 < s1["object_pixel_fraction_graspable"] < 1
    lab = load_graspness(tmp_path / "graspness" / "box_scene" / "view_0000.npz")
    ref = box_graspness.label_view(box_views[0])[0]
    np.testing.assert_allclose(lab.graspness, ref)  # stored points give the computed points' labels
    assert (load_graspness(tmp_path / "graspness" / "no_grasps" / "view_0000.npz").graspness == 0).all()

    s2 = compute_dataset_graspness(tmp_path)
    assert (s2["views_labelled"], s2["views_skipped"]) == (0, 4)
    assert s2["object_pixel_fraction_graspable"] == pytest.approx(s1["object_pixel_fraction_graspable"])

    save_grasps(grasps.subset([0, 0]), tmp_path / "grasps" / "box_scene.npz")  # new grasp file content
    (tmp_path / "graspness" / "no_grasps" / "view_0001.npz").write_bytes(b"junk")
    s3 = compute_dataset_graspness(tmp_path)
    assert (s3["views_labelled"], s3["views_skipped"]) == (4, 0)  # both scenes redone: new grasps, a bad label
    lab2 = load_graspness(tmp_path / "graspness" / "box_scene" / "view_0000.npz")
    assert lab2.num_grasps == 2
    np.testing.assert_allclose(lab2.graspness, 2 * lab.graspness, rtol=1e-6)


def test_dataset_without_views_is_an_error(tmp_path):
    from cadgrasp.examples import BOX_SCENE

    shutil.copy(BOX_SCENE, tmp_path / "box_scene.json")
    with pytest.raises(CadGraspError, match="cadgrasp scenes render"):
        compute_dataset_graspness(tmp_path)
