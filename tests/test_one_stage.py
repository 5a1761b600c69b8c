"""The one-stage baseline's conversion: a stored grasp -> the wrist model's training target -> back to the grasp."""

import shutil

import numpy as np
import pytest

from cadgrasp.data.datasets import GraspPoseConfig, GraspPoseDataset, ViewCloudConfig
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.render import RenderConfig, render_scenes
from cadgrasp.errors import InputError
from cadgrasp.examples import BOX_SCENE
from cadgrasp.formats import save_grasps
from cadgrasp.geometry.transforms import invert_transform
from cadgrasp.models.wrist_diffusion import WristDiffusion, WristDiffusionConfig
from cadgrasp.predict.one_stage import grasps_from_wrist_samples, wrist_to_table


@pytest.fixture(scope="module")
def root(tmp_path_factory, turned_box_grasps):
    r = tmp_path_factory.mktemp("one_stage")
    shutil.copy(BOX_SCENE, r / "box_scene.json")
    save_grasps(turned_box_grasps, DatasetLayout(r).grasps("box_scene"))
    render_scenes(r, RenderConfig(views=2, size=(160, 120), backend="raycast"))
    return r


def _random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q *= np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1
    return q


@pytest.mark.parametrize("augment", [False, True])
def test_round_trip_dataset_target_to_table_wrist(root, turned_box_grasps, augment):
    ds = GraspPoseDataset(
        root, GraspPoseConfig(ViewCloudConfig(n_points=2000, labels=False, augment=augment), grasps_per_view=8)
    )
    model = WristDiffusion(WristDiffusionConfig(feature_dim=8, hidden_dims=(16, 16), joint_hidden=8))
    checked = 0
    for i in range(len(ds)):
        s = ds.sample(i)
        ok = s["grasp_valid"].numpy()
        if not ok.any():
            continue
        # the wrist model's pose vector of the target and its decoding (the projection to SO(3) is exact here)
        x = model.encode(s["R_camera_ibs"].double(), s["T_camera_wrist"][:, :3, 3].double(), s["seed_point"].double())
        R, t = model.decode(x, s["seed_point"].double())
        T_table_cam = invert_transform(s["T_camera_table"].numpy().astype(np.float64))  # camera' -> table
        g = grasps_from_wrist_samples(R.numpy(), t.numpy(), s["joints"].numpy(), T_table_cam, "leap")
        gi = s["grasp_index"].numpy()
        ref = turned_box_grasps.subset(gi[ok])
        assert np.allclose(g.T_table_wrist[ok], ref.T_table_wrist, atol=1e-5)
        assert np.allclose(g.q[ok], ref.q, atol=1e-6)
        assert g.joint_names == ref.joint_names and g.hand == "leap"
        checked += int(ok.sum())
    assert checked > 0


@pytest.mark.parametrize("hand", ["leap", "allegro"])
def test_wrist_to_table_inverts_the_target_rule(hand):
    """For a hand whose palm is turned against its root (Allegro), the root rotation is recovered, not the palm's."""
    from cadgrasp.kinematics.registry import get_hand

    spec = get_hand(hand)
    rng = np.random.default_rng(0)
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, :3] = _random_rotations(5, rng)
    T[:, :3, 3] = rng.normal(scale=0.1, size=(5, 3))
    Tc = np.eye(4)
    Tc[:3, :3] = _random_rotations(1, rng)[0]
    Tc[:3, 3] = [0.3, -0.2, 0.6]
    T_cam_table = invert_transform(Tc)
    R_camera_ibs = T_cam_table[:3, :3] @ T[:, :3, :3] @ spec.T_root_palm_np[:3, :3]  # the dataset's rule
    t_camera_wrist = T[:, :3, 3] @ T_cam_table[:3, :3].T + T_cam_table[:3, 3]
    out = wrist_to_table(R_camera_ibs, t_camera_wrist, Tc, hand)
    assert np.allclose(out, T, atol=1e-10)
    if hand == "allegro":  # the palm alignment matters: dropping it would give another pose
        assert not np.allclose(wrist_to_table(R_camera_ibs, t_camera_wrist, Tc, "leap"), T, atol=1e-3)


def test_wrong_joint_count_is_refused():
    with pytest.raises(InputError, match="joint head"):
        grasps_from_wrist_samples(np.eye(3)[None], np.zeros((1, 3)), np.zeros((1, 12)), np.eye(4), "leap")
    with pytest.raises(InputError, match="T_table_camera"):
        wrist_to_table(np.eye(3)[None], np.zeros((1, 3)), np.eye(3), "leap")


@pytest.mark.parametrize("hand", ["leap", "allegro"])
def test_baseline_keeps_the_argmax_and_agrees_with_the_stage1_conversion(hand):
    """``OneStageBaseline`` on table-frame samples of ``LearnedStage1.sample_wrists``: the top score's pose and
    joints, the same root pose as ``LearnedWristSamples.T_table_wrist``."""
    from cadgrasp.predict.one_stage import OneStageBaseline
    from cadgrasp.stage1.learned import LearnedWristSamples
    from cadgrasp.structures import Observation

    rng = np.random.default_rng(1)
    S = 6
    samples = LearnedWristSamples(
        rotation=_random_rotations(S, rng),
        point=rng.normal(scale=0.05, size=(S, 3)),
        wrist_translation=rng.normal(scale=0.1, size=(S, 3)),
        joints=rng.uniform(-0.2, 1.0, size=(S, 16)),
        score=np.array([-3.0, 2.0, 5.0, 1.0, 4.9, -1.0]),
        log_prob=np.zeros(S),
        graspness=np.zeros(S),
        seed_index=np.arange(S),
    )

    class Fake:
        last_timings = {"scene_network": 0.1, "wrist_sampling": 0.2}

        def sample_wrists(self, observation):
            return samples

    obs = Observation(np.zeros((3, 3), np.float32), np.eye(4))
    pred = OneStageBaseline(Fake(), hand)(obs)
    assert len(pred.grasps) == 1 and pred.grasps.hand == hand
    assert np.allclose(pred.grasps.T_table_wrist[0], samples.T_table_wrist(hand)[2], atol=1e-12)
    assert np.allclose(pred.grasps.q[0], samples.joints[2]) and pred.grasps.score[0] == 5.0
    assert np.allclose(pred.grasps.point[0], samples.point[2])
    assert pred.timings["wrist_sampling"] == 0.2 and pred.timings["total"] >= 0
