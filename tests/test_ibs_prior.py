"""The IBS model's hand-template prior (cadgrasp.ibs.prior): distances against brute force, the template against
the grasps it summarizes, and the model switch (save / load, fine-tuning a prior-less model into it)."""

import itertools

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from cadgrasp.errors import ConfigError
from cadgrasp.ibs.frame import ibs_frame
from cadgrasp.ibs.grid import IBSGrid
from cadgrasp.ibs.prior import (
    LEAP_MEAN_Q,
    LEAP_MEAN_ROOT_IN_IBS_M,
    PRIOR_CHANNELS,
    chebyshev_distance,
    hand_distance,
    hand_template_grid,
    mean_hand_in_ibs,
    prior_channels,
)
from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.models.ibs_diffusion import IBSDiffusion, IBSDiffusionConfig
from cadgrasp.models.pretrained import PretrainedModel
from cadgrasp.structures import GraspSet
from cadgrasp.threads import torch_threads
from cadgrasp.training.ibs_task import TASK
from cadgrasp.training.trainer import load_init_weights


@pytest.fixture(autouse=True)
def one_thread():
    with torch_threads(1):
        yield


def brute_chebyshev(occ: np.ndarray, cap: int) -> np.ndarray:
    """Slow and obvious: for every voxel, the smallest max-norm index distance to an occupied voxel, capped."""
    R = occ.shape[0]
    full = np.argwhere(occ)
    out = np.full(occ.shape, float(cap))
    for ijk in itertools.product(range(R), repeat=3):
        if len(full):
            out[ijk] = min(cap, np.abs(full - np.array(ijk)).max(1).min())
    return out


@pytest.mark.parametrize("density", [0.0, 0.01, 0.2])
def test_chebyshev_distance_matches_brute_force(density):
    rng = np.random.default_rng(3)
    occ = rng.random((7, 7, 7)) < density
    got = chebyshev_distance(torch.tensor(occ, dtype=torch.float32)[None, None], cap=4)[0, 0].numpy()
    np.testing.assert_array_equal(got, brute_chebyshev(occ, 4))


def test_prior_channels_are_the_scene_and_hand_distances_and_their_difference():
    rng = np.random.default_rng(0)
    cond = torch.tensor(rng.random((2, 1, 8, 8, 8)) < 0.05, dtype=torch.float32)
    hand = torch.zeros(8, 8, 8)
    hand[4, 2:6, 3] = 1.0
    out = prior_channels(cond, hand_distance(hand, cap=3), cap=3)
    assert out.shape == (2, 1 + PRIOR_CHANNELS, 8, 8, 8)
    torch.testing.assert_close(out[:, 0], cond[:, 0])
    assert (out[:, 1][cond[:, 0] > 0] == 0).all() and out[:, 1].max() == 1.0
    d_hand = torch.tensor(brute_chebyshev(hand.numpy() > 0, 3) / 3).float()
    torch.testing.assert_close(out[:, 2], d_hand.expand(2, -1, -1, -1))
    torch.testing.assert_close(out[:, 3], out[:, 1] - out[:, 2])


def test_template_moves_with_its_root_and_is_on_the_palm_side():
    g = IBSGrid(40, 0.2)
    base = hand_template_grid("leap", LEAP_MEAN_ROOT_IN_IBS_M, LEAP_MEAN_Q, g)
    r = np.array(LEAP_MEAN_ROOT_IN_IBS_M)
    moved = hand_template_grid("leap", tuple(r + [2 * g.voxel_m, 0, 0]), LEAP_MEAN_Q, g)
    assert base.shape == (40, 40, 40) and 1000 < base.sum() < 10_000
    # two voxels along x shift the voxels by two (up to the samples on voxel faces and the cube's border)
    shifted = np.zeros_like(base)
    shifted[2:] = base[:-2]
    assert (shifted * moved).sum() / max(moved.sum(), 1) > 0.95
    # the grasp point (the IBS origin) is not inside the template hand: the hand lies around it
    assert base[19:21, 19:21, 19:21].sum() == 0
    with pytest.raises(ConfigError, match="joints"):
        hand_template_grid("leap", LEAP_MEAN_ROOT_IN_IBS_M, LEAP_MEAN_Q[:-1], g)


def test_mean_hand_recovers_the_grasps_root_offset_and_joints():
    hand = HandModel("leap", dtype=torch.float32)
    rng = np.random.default_rng(1)
    n = 5
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=2).as_matrix()
    T[:, :3, 3] = rng.normal(size=(n, 3)) * 0.1
    q = rng.uniform(0, 0.5, size=(n, hand.spec.num_joints))
    root = np.array([0.01, 0.03, 0.08])
    R_palm = ibs_frame(T, np.zeros((n, 3)), hand.spec)[:, :3, :3]
    point = T[:, :3, 3] - np.einsum("nij,j->ni", R_palm, root)  # so the root sits at `root` in every IBS frame
    g = GraspSet(hand="leap", joint_names=hand.spec.joint_names, T_table_wrist=T, q=q, point=point)
    got_root, got_q = mean_hand_in_ibs([g], hand)
    np.testing.assert_allclose(got_root, root, atol=1e-12)
    np.testing.assert_allclose(got_q, q.mean(0))


def small_prior(**kw) -> IBSDiffusionConfig:
    return IBSDiffusionConfig(**{"resolution": 16, "base_channels": 4, "hand_prior": "leap", **kw})


def test_prior_is_a_config_switch_off_by_default_and_on_in_the_cpu_preset(tmp_path):
    assert IBSDiffusionConfig().hand_prior is None and TASK.presets["gpu"][0].hand_prior is None
    assert TASK.presets["cpu"][0].hand_prior == "leap"
    with pytest.raises(ConfigError, match="hand_prior_root_m"):
        IBSDiffusionConfig(hand_prior_root_m=(0.0, 0.1))
    model = IBSDiffusion(small_prior(dropout=0.0)).eval()
    assert model.unet.scene.stem.weight.shape[1] == 1 + PRIOR_CHANNELS
    model.save_pretrained(tmp_path / "m")
    back = PretrainedModel.from_pretrained(tmp_path / "m").eval()
    cond = (torch.rand(2, 1, 16, 16, 16, generator=torch.Generator().manual_seed(0)) > 0.9).float()
    g = lambda: torch.Generator().manual_seed(5)  # noqa: E731
    with torch.no_grad():
        torch.testing.assert_close(back.sample(cond, "fast", 2, g()), model.sample(cond, "fast", 2, g()))


def test_a_prior_less_model_fine_tuned_into_the_prior_starts_from_its_own_outputs(tmp_path):
    old = IBSDiffusion(IBSDiffusionConfig(resolution=16, base_channels=4, dropout=0.0))
    old.save_pretrained(tmp_path / "old")
    new = IBSDiffusion(small_prior(dropout=0.0))
    load_init_weights(new, tmp_path / "old")
    old, new = old.double().eval(), new.double().eval()
    x = torch.randn(2, 2, 16, 16, 16, dtype=torch.float64)
    cond = (torch.rand(2, 1, 16, 16, 16) > 0.9).double()
    lam = torch.tensor([0.0, 2.0], dtype=torch.float64)
    with torch.no_grad():
        torch.testing.assert_close(new(x, lam, cond), old(x, lam, cond), rtol=0, atol=0)
    # and the prior channels do matter once their weights are not zero
    with torch.no_grad():
        new.unet.scene.stem.weight[:, 1:] = 0.1
        assert (new(x, lam, cond) - old(x, lam, cond)).abs().max() > 1e-3


def test_the_cached_hand_distance_follows_a_loaded_template():
    model = IBSDiffusion(small_prior())
    state = model.state_dict()
    assert "unet.scene.hand_distance" not in state  # derived, not saved
    state["unet.scene.hand_grid"] = torch.zeros_like(state["unet.scene.hand_grid"])
    state["unet.scene.hand_grid"][8, 8, 8] = 1.0
    model.load_state_dict(state)
    scene = model.unet.scene
    torch.testing.assert_close(scene.hand_distance, hand_distance(scene.hand_grid, scene.prior_cap))
    assert scene.hand_distance[0, 0, 8, 8, 8] == 0 and scene.hand_distance.max() == 1.0
