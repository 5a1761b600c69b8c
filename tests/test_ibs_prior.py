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
    hand_template_grids,
    mean_hand_in_ibs,
    prior_channels,
    template_bisector,
    zero_crossing_voxels,
)
from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.models.ibs_diffusion import IBSDiffusion, IBSDiffusionConfig, alpha_sigma, project_x0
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


# ------------------------------------------------ the template bisector (the "template" sampler's start)


def slow_zero_crossing(D: np.ndarray) -> np.ndarray:
    """Slow and obvious: voxel by voxel, D = 0 or a 6-neighbour of the other sign whose |D| is no smaller."""
    out = np.zeros(D.shape, dtype=bool)
    R = D.shape
    for ijk in itertools.product(*(range(n) for n in R)):
        if D[ijk] == 0:
            out[ijk] = True
            continue
        for axis, step in itertools.product(range(3), (-1, 1)):
            n = list(ijk)
            n[axis] += step
            if 0 <= n[axis] < R[axis] and np.sign(D[tuple(n)]) != np.sign(D[ijk]) and abs(D[ijk]) <= abs(D[tuple(n)]):
                out[ijk] = True
    return out


def test_zero_crossings_match_the_slow_rule():
    rng = np.random.default_rng(7)
    D = rng.normal(size=(6, 7, 5)).round(1)  # rounding makes ties and exact zeros
    np.testing.assert_array_equal(zero_crossing_voxels(D), slow_zero_crossing(D))


def brute_distance(occ: np.ndarray) -> np.ndarray:
    """Euclidean distance [voxels] from every voxel centre to the nearest occupied one, by brute force."""
    R = occ.shape[0]
    idx = np.argwhere(np.ones(occ.shape, bool))
    full = np.argwhere(occ)
    return np.linalg.norm(idx[:, None] - full[None], axis=-1).min(1).reshape(R, R, R)


def test_template_bisector_surface_matches_brute_force_distances():
    rng = np.random.default_rng(1)
    grid = IBSGrid(8, 0.04)
    scene, hand = rng.random((8, 8, 8)) < 0.03, rng.random((8, 8, 8)) < 0.03
    occ, _, _ = template_bisector(scene, hand, hand, grid)
    np.testing.assert_array_equal(occ, slow_zero_crossing(brute_distance(scene) - brute_distance(hand)))


def test_template_bisector_of_two_planes_is_their_mid_plane_with_contacts_near_the_grasp_point():
    grid = IBSGrid(40, 0.2)  # 5 mm voxels, the grasp point (origin) at the corner of voxels 19 and 20
    scene, hand, thumb = (np.zeros((40, 40, 40), bool) for _ in range(3))
    scene[:, :, 16] = True
    hand[:, :, 20] = True
    occ, other, th = template_bisector(scene, hand, thumb, grid)
    expected = np.zeros_like(occ)
    expected[:, :, 18] = True  # two voxels from each plane
    np.testing.assert_array_equal(occ, expected)
    assert not other.any() and not th.any()  # 2 voxels from both: farther than the contact rule's 1.5
    scene[:, :, 16], scene[:, :, 18] = False, True  # planes 2 voxels apart: the surface at 19, 1 voxel from each
    thumb[:20, :, 20] = True  # the thumb is the half-plane i < 20
    hand[:, :, 20] = True
    occ, other, th = template_bisector(scene, hand, thumb, grid)
    assert occ[:, :, 19].all() and occ.sum() == 40 * 40
    c = grid.centres().numpy().reshape(40, 40, 40, 3)
    # contacts: the surface within 1.5 voxels of the target (observed voxels < 6 cm from the grasp point)
    near = occ & (np.linalg.norm(c - np.array([0, 0, c[0, 0, 18, 2]]), axis=-1) < 0.06 + 1.5 * grid.voxel_m)
    contact = other | th
    assert contact.any() and not (contact & ~near).any() and not (other & th).any()
    assert th[:18].any() and not th[22:].any() and other[22:].any()  # thumb where the thumb is (within 1.7 voxels)
    assert not template_bisector(np.zeros_like(scene), hand, thumb, grid)[0].any()  # nothing observed, no surface


def test_template_grids_are_the_hand_and_its_thumb():
    grid = IBSGrid(40, 0.2)
    hand, thumb = hand_template_grids("leap", LEAP_MEAN_ROOT_IN_IBS_M, LEAP_MEAN_Q, grid)
    np.testing.assert_array_equal(hand, hand_template_grid("leap", LEAP_MEAN_ROOT_IN_IBS_M, LEAP_MEAN_Q, grid))
    assert 0 < thumb.sum() < hand.sum() and not (thumb > hand).any()


class TwoPlanes(torch.nn.Module):
    """The exact E[x0 | x_t] of data x0 = a or b with probability 1/2 each (a known answer for the sampler)."""

    def __init__(self, a: torch.Tensor, b: torch.Tensor) -> None:
        super().__init__()
        self.a, self.b = a, b

    def forward(self, x_t, lam, cond, self_cond=None):
        alpha, sigma = (v.view(-1, 1, 1, 1, 1) for v in alpha_sigma(lam))
        la = -((x_t - alpha * self.a) ** 2).flatten(1).sum(1) / (2 * sigma.flatten() ** 2)
        lb = -((x_t - alpha * self.b) ** 2).flatten(1).sum(1) / (2 * sigma.flatten() ** 2)
        w = torch.sigmoid(la - lb).view(-1, 1, 1, 1, 1)
        return w * self.a + (1 - w) * self.b


def plane_target(i: int, R: int = 16) -> torch.Tensor:
    x = -torch.ones(1, 2, R, R, R)
    x[0, 0, i] = 1.0
    return x


@pytest.mark.parametrize("start_t,draws_b", [(0.1, False), (1.0, True)])
def test_template_sampler_starts_from_the_template(monkeypatch, start_t, draws_b):
    a, b = plane_target(4), plane_target(10)
    model = IBSDiffusion(small_prior(template_start_t=start_t))
    model.unet = TwoPlanes(a, b)
    monkeypatch.setattr(model, "template", lambda cond: a.expand(len(cond), -1, -1, -1, -1))
    out = model.sample(torch.zeros(32, 1, 16, 16, 16), "template", generator=torch.Generator().manual_seed(0))
    is_a, is_b = ((out == x).flatten(1).all(1) for x in (a, b))
    assert (is_a | is_b).all()  # the template's size is the budget: each sample is exactly one of the two planes
    # near the data (t = 0.1) the chain stays at the template's mode; from pure noise (t = 1) it draws both
    assert is_b.any() == draws_b and is_a.any()


def test_template_start_can_be_given_per_call(monkeypatch):
    a, b = plane_target(4), plane_target(10)
    models = [IBSDiffusion(small_prior(template_start_t=t)) for t in (0.1, 0.4)]
    for m in models:
        m.unet = TwoPlanes(a, b)
        monkeypatch.setattr(m, "template", lambda cond: a.expand(len(cond), -1, -1, -1, -1))
    cond = torch.zeros(8, 1, 16, 16, 16)
    g = lambda: torch.Generator().manual_seed(1)  # noqa: E731
    own = models[0].sample(cond, "template", generator=g())
    assert torch.equal(models[1].sample(cond, "template", generator=g(), start_t=0.1), own)
    with pytest.raises(ConfigError, match="start_t"):
        models[1].sample(cond, "template", start_t=0.0)


def test_template_sampler_keeps_the_templates_size_and_needs_a_prior():
    model = IBSDiffusion(small_prior())
    cond = torch.zeros(2, 1, 16, 16, 16)
    cond[0, 0, :, :, 5] = 1.0  # a table-like plane under the template hand
    cond[1, 0, 4:12, 4:12, 7] = 1.0
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    out = model.sample(cond, "template", generator=g())
    assert torch.equal(out, model.sample(cond, "template", generator=g())) and out.shape == (2, 2, 16, 16, 16)
    assert set(out[:, 0].unique().tolist()) <= {-1.0, 1.0} and set(out[:, 1].unique().tolist()) <= {-1.0, 1.0, 2.0}
    start = model.template(cond)
    size = (start[:, 0] > 0).flatten(1).sum(1)
    assert (size > 0).all()
    occ, contact = (out[:, 0] > 0).flatten(1).sum(1), (out[:, 1] > 0.5).flatten(1).sum(1)
    assert (occ >= size).all() and (occ <= size + contact).all()
    with pytest.raises(ConfigError, match="hand prior"):
        IBSDiffusion(IBSDiffusionConfig(resolution=16, base_channels=4)).sample(cond, "template")


def test_budget_per_sample_is_each_rows_own_budget():
    x = torch.randn(3, 2, 8, 8, 8, generator=torch.Generator().manual_seed(2))
    budgets = torch.tensor([5, 40, 300])
    out = project_x0(x, 0.3, occupancy_budget=budgets)
    for b, k in enumerate(budgets.tolist()):
        torch.testing.assert_close(out[b : b + 1], project_x0(x[b : b + 1], 0.3, occupancy_budget=k))
