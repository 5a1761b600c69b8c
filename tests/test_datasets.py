"""Training datasets (cadgrasp.data.datasets) on a tiny box dataset: shapes, frames, determinism, errors."""

import shutil

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from cadgrasp.data.datasets import (
    DatasetError,
    GraspPoseConfig,
    GraspPoseDataset,
    IBSGridConfig,
    IBSGridDataset,
    ViewCloudConfig,
    ViewCloudDataset,
)
from cadgrasp.data.datasets._common import crop_view, sample_cloud
from cadgrasp.data.graspness import compute_dataset_graspness
from cadgrasp.data.ibs_labels import IBSDatasetConfig, compute_dataset_ibs
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.render import RenderConfig, render_scenes
from cadgrasp.errors import CadGraspError, ConfigError
from cadgrasp.examples import BOX_SCENE
from cadgrasp.formats import load_grasps, save_grasps
from cadgrasp.formats.graspness import load_graspness
from cadgrasp.formats.ibs import load_ibs
from cadgrasp.formats.views import load_view
from cadgrasp.geometry.transforms import invert_transform
from cadgrasp.ibs.encoding import ibs_point_sets, to_network_target
from cadgrasp.rendering.pointcloud import CloudConfig, backproject, view_to_observation

N = 2000


@pytest.fixture(scope="module")
def root(tmp_path_factory, turned_box_grasps):
    r = tmp_path_factory.mktemp("ds")
    shutil.copy(BOX_SCENE, r / "box_scene.json")
    save_grasps(turned_box_grasps, DatasetLayout(r).grasps("box_scene"))
    render_scenes(r, RenderConfig(views=2, size=(160, 120), backend="raycast"))
    compute_dataset_graspness(r)
    compute_dataset_ibs(r, IBSDatasetConfig(views="all"))
    return r


@pytest.mark.slow
def test_view_cloud_shapes_labels_and_frames(root):
    ds = ViewCloudDataset(root, ViewCloudConfig(n_points=N))
    assert len(ds) == 2
    s = ds.sample(1, epoch=0)
    assert s["points"].shape == (N, 3) and s["points"].dtype == torch.float32
    for k in ("objectness", "segment", "pixel_index"):
        assert s[k].shape == (N,) and s[k].dtype == torch.int64
    assert s["graspness"].shape == (N,) and s["graspness"].dtype == torch.float32
    assert s["item"].shape == () and s["view"].shape == () and int(s["view"]) == 1  # as docs/datasets.md
    view = load_view(DatasetLayout(root).view("box_scene", 1))
    label = load_graspness(DatasetLayout(root).graspness("box_scene", 1))
    pix = s["pixel_index"].numpy()
    # objectness agrees with the view's segmentation, the target is log(g + 1e-3) of the label file's g
    assert np.array_equal(s["objectness"].numpy(), (view.segmentation.reshape(-1)[pix] > 0).astype(np.int64))
    assert s["objectness"].sum() > 0 and (s["objectness"] == 0).sum() > 0
    g = label.graspness.reshape(-1)[pix]
    assert np.allclose(s["graspness"].numpy(), np.log(g + 1e-3), atol=1e-6)
    assert s["graspness"].max() > np.log(0.01 + 1e-3)  # graspable points exist near the grasp points
    # undoing R_aug gives the camera-frame back-projection of each point's pixel
    pc, idx = backproject(view)
    ref = np.zeros((view.depth.size, 3))
    ref[idx] = pc
    R = s["R_aug"].numpy().astype(np.float64)
    assert not np.allclose(R, np.eye(3), atol=1e-3)
    assert np.allclose(s["points"].numpy() @ R, ref[pix], atol=1e-5)
    # T_camera_table maps table-frame points into the same (augmented) camera frame
    T = s["T_camera_table"].numpy().astype(np.float64)
    pt = ref[pix] @ view.T_table_camera[:3, :3].T + view.T_table_camera[:3, 3]
    assert np.allclose(pt @ T[:3, :3].T + T[:3, 3], s["points"].numpy(), atol=1e-5)


def test_cached_crop_draws_the_clouds_of_view_to_observation(root):
    view = load_view(DatasetLayout(root).view("box_scene", 0))
    a = view_to_observation(view, CloudConfig(N, 0.2), seed=7)
    b = sample_cloud(crop_view(view, 0.2), N, seed=7)
    assert np.array_equal(a.points_table, b.points_table) and np.array_equal(a.pixel_index, b.pixel_index)
    assert np.array_equal(a.labels, b.labels)


def test_samples_are_deterministic_and_epochs_differ(root):
    ds = ViewCloudDataset(root, ViewCloudConfig(n_points=N, cache=False))
    a, b = ds.sample(0, epoch=3), ViewCloudDataset(root, ViewCloudConfig(n_points=N)).sample(0, epoch=3)
    assert all(torch.equal(a[k], b[k]) for k in a)
    c = ds.sample(0, epoch=4)
    assert not torch.equal(a["R_aug"], c["R_aug"]) and not torch.equal(a["pixel_index"], c["pixel_index"])
    ds.set_epoch(4)
    assert torch.equal(ds[0]["points"], c["points"])
    other = ViewCloudDataset(root, ViewCloudConfig(n_points=N, seed=1)).sample(0, epoch=3)
    assert not torch.equal(a["points"], other["points"])


def test_grasps_map_into_the_camera_frame_and_back(root):
    ds = GraspPoseDataset(root, GraspPoseConfig(ViewCloudConfig(n_points=N), grasps_per_view=8))
    grasps = load_grasps(DatasetLayout(root).grasps("box_scene"))
    found = 0
    for i in range(len(ds)):
        s = ds.sample(i, epoch=0)
        assert s["R_camera_ibs"].shape == (8, 3, 3) and s["T_camera_wrist"].shape == (8, 4, 4)
        assert s["joints"].shape == (8, 16) and s["seed_index"].dtype == torch.int64
        if not s["grasp_valid"].any():
            continue
        found += 1
        assert s["grasp_valid"].all()
        T_table_cam = invert_transform(s["T_camera_table"].numpy().astype(np.float64))
        gi = s["grasp_index"].numpy()
        p = s["point"].numpy().astype(np.float64)
        assert np.allclose(p @ T_table_cam[:3, :3].T + T_table_cam[:3, 3], grasps.point[gi], atol=1e-5)
        assert np.allclose(T_table_cam @ s["T_camera_wrist"].numpy(), grasps.T_table_wrist[gi], atol=1e-5)
        assert np.allclose(s["joints"].numpy(), grasps.q[gi], atol=1e-6)
        # LEAP's palm frame has the root's rotation: the IBS rotation is the wrist rotation
        assert np.allclose(s["R_camera_ibs"].numpy(), s["T_camera_wrist"].numpy()[:, :3, :3], atol=1e-6)
        # the seed is a cloud point within the 6 mm assignment radius of the grasp point
        assert torch.equal(s["seed_point"], s["points"][s["seed_index"]])
        assert np.linalg.norm(s["seed_point"].numpy() - p, axis=1).max() <= 0.006 + 1e-6
    assert found >= 1


def test_rotation_augmentation_moves_grasps_with_the_points(root):
    cfg = GraspPoseConfig(ViewCloudConfig(n_points=N, augment=False), grasps_per_view=8)
    off = GraspPoseDataset(root, cfg)
    on = GraspPoseDataset(root, GraspPoseConfig(ViewCloudConfig(n_points=N), grasps_per_view=8))
    i = next(i for i in range(len(on)) if on.sample(i, 0)["grasp_valid"].any())
    a, b = off.sample(i, 0), on.sample(i, 0)
    R = b["R_aug"].numpy().astype(np.float64)
    assert torch.equal(a["grasp_index"], b["grasp_index"]) and torch.equal(a["seed_index"], b["seed_index"])
    assert np.allclose(a["points"].numpy() @ R.T, b["points"].numpy(), atol=1e-5)
    assert np.allclose(a["point"].numpy() @ R.T, b["point"].numpy(), atol=1e-5)
    assert np.allclose(R @ a["R_camera_ibs"].numpy(), b["R_camera_ibs"].numpy(), atol=1e-5)
    d_a = np.linalg.norm(a["points"].numpy()[None] - a["point"].numpy()[:, None], axis=-1)
    d_b = np.linalg.norm(b["points"].numpy()[None] - b["point"].numpy()[:, None], axis=-1)
    assert np.allclose(d_a, d_b, atol=1e-5)


def test_ibs_grids_target_condition_and_frames(root):
    ds = IBSGridDataset(root, IBSGridConfig(n_points=N, ibs_per_item=3))
    assert len(ds) >= 1
    s = ds.sample(0, epoch=0)
    assert s["target"].shape == (3, 2, 40, 40, 40) and s["condition"].shape == (3, 1, 40, 40, 40)
    assert s["target"].dtype == torch.float32 and s["condition"].dtype == torch.float32
    assert s["item"].shape == () and s["view"].shape == ()  # 0-d, as docs/datasets.md (was (1,))
    ibs, _, _ = load_ibs(DatasetLayout(root).ibs("box_scene"))
    view = load_view(DatasetLayout(root).view("box_scene", int(s["view"])))
    for m, i in enumerate(s["ibs_index"].tolist()):
        it = ibs[i]
        assert np.array_equal(s["target"][m].numpy(), to_network_target(it))
        T = invert_transform(view.T_table_camera) @ it.T_table_ibs
        assert np.allclose(s["T_camera_ibs"][m].numpy(), T, atol=1e-6)
        # the observed box surface lies next to the IBS contacts: condition voxels within 1 cm of them
        occ = np.argwhere(s["condition"][m, 0].numpy() > 0)
        centres = -0.1 + 0.005 * (occ + 0.5)
        contacts = np.concatenate([v for k, v in ibs_point_sets(it).items() if k != "surface"])
        assert len(occ) > 0 and len(contacts) > 0
        assert np.linalg.norm(centres[None] - contacts[:, None], axis=-1).min() <= 0.01
    a, b = ds.sample(0, 1), ds.sample(0, 1)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(ds.sample(0, 2)["condition"], a["condition"]) or len(ds.visible[0]) == 1


def test_batches_collate(root):
    ds = GraspPoseDataset(root, GraspPoseConfig(ViewCloudConfig(n_points=N), grasps_per_view=4))
    batch = next(iter(DataLoader(ds, batch_size=2)))
    assert batch["points"].shape == (2, N, 3) and batch["R_camera_ibs"].shape == (2, 4, 3, 3)


def test_missing_inputs_name_the_command(tmp_path, root):
    with pytest.raises(CadGraspError, match="cadgrasp scenes generate"):
        ViewCloudDataset(tmp_path)
    shutil.copy(BOX_SCENE, tmp_path / "box_scene.json")
    with pytest.raises(DatasetError, match="cadgrasp data prepare DIR"):
        ViewCloudDataset(tmp_path)
    shutil.copytree(root / "views", tmp_path / "views")
    with pytest.raises(DatasetError, match="cadgrasp data prepare DIR"):
        ViewCloudDataset(tmp_path)
    assert len(ViewCloudDataset(tmp_path, ViewCloudConfig(labels=False))) == 2
    with pytest.raises(DatasetError, match="cadgrasp synth DIR"):
        GraspPoseDataset(tmp_path, GraspPoseConfig(ViewCloudConfig(labels=False)))
    with pytest.raises(DatasetError, match="cadgrasp data prepare DIR"):
        IBSGridDataset(tmp_path)
    g = load_grasps(DatasetLayout(root).grasps("box_scene"))
    g.point = None
    save_grasps(g, DatasetLayout(tmp_path).grasps("box_scene"))
    ds = GraspPoseDataset(tmp_path, GraspPoseConfig(ViewCloudConfig(labels=False)))
    with pytest.raises(DatasetError, match="no grasp points"):
        ds.sample(0)
    shutil.copytree(root / "ibs", tmp_path / "ibs")  # the IBS origins are the grasp points
    ds = GraspPoseDataset(tmp_path, GraspPoseConfig(ViewCloudConfig(labels=False)))
    assert np.allclose(ds.scene_grasps("box_scene").point, load_grasps(root / "grasps" / "box_scene.npz").point)


def test_configs_are_validated():
    with pytest.raises(ConfigError, match="n_points"):
        ViewCloudConfig(n_points=0)
    with pytest.raises(ConfigError, match="radius_m"):
        GraspPoseConfig(radius_m=0.0)
    with pytest.raises(ConfigError, match="ibs_per_item"):
        IBSGridConfig(ibs_per_item=0)
