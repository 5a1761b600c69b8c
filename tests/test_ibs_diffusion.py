"""IBS occupancy diffusion: UNet, log-SNR schedule, ancestral / fast samplers with projection, training.

Every test runs at small width (and mostly small R) on CPU in a few seconds.
"""

import math
import shutil

import numpy as np
import pytest
import torch
from torch import nn

from cadgrasp.configs import config_from_dict, config_to_dict
from cadgrasp.data.ibs_labels import IBSDatasetConfig, compute_dataset_ibs
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.render import RenderConfig, render_scenes
from cadgrasp.errors import ConfigError, InputError
from cadgrasp.examples import BOX_SCENE
from cadgrasp.formats import save_grasps
from cadgrasp.ibs.encoding import to_network_target
from cadgrasp.models.ibs_diffusion import (
    IBSDiffusion,
    IBSDiffusionConfig,
    alpha_sigma,
    denoise_step,
    ibs_loss,
    log_snr,
    occupancy_metrics,
    project_x0,
    time_grid,
)
from cadgrasp.models.ibs_unet import Conv3d, IBSUNet, ResnetBlock
from cadgrasp.models.pretrained import PretrainedModel
from cadgrasp.structures import SparseIBS
from cadgrasp.threads import torch_threads
from cadgrasp.training import train as train_run
from cadgrasp.training.ibs_task import TASK


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread: on a shared 2-core machine, 2 OpenMP threads ran these small convs 10-30x slower."""
    with torch_threads(1):
        yield


def small(**kw) -> IBSDiffusionConfig:
    base = {"resolution": 16, "base_channels": 4, "norm": "group", "fast_steps": 4}
    return IBSDiffusionConfig(**{**base, **kw})


def toy_target(B: int, R: int, shift: int = 0) -> torch.Tensor:
    """(B, 2, R, R, R): a plane of surface at i = R/2 + shift with a thumb patch and an other-finger patch."""
    x = -torch.ones(B, 2, R, R, R)
    i = R // 2 + shift
    x[:, 0, i] = 1.0
    x[:, 1, i, : R // 4, : R // 4] = 2.0
    x[:, 1, i, -R // 4 :, -R // 4 :] = 1.0
    return x


# ---------------------------------------------------------------- UNet


@pytest.mark.parametrize("R,C", [(16, 4), (40, 4)])
def test_unet_shapes(R, C):
    net = IBSUNet(R, C, "group").eval()
    x, cond = torch.randn(2, 2, R, R, R), (torch.rand(2, 1, R, R, R) < 0.1).float()
    with torch.no_grad():
        y = net(x, torch.tensor([3.0, -2.0]), cond, torch.zeros_like(x))
    assert y.shape == (2, 2, R, R, R) and torch.isfinite(y).all()


def test_unet_paper_width_has_the_official_parameter_count():
    n = sum(p.numel() for p in IBSUNet(40, 32).parameters())
    assert abs(n / 1e6 - 18.5) < 0.1  # reference section 4: ~18.5 M


def test_unet_rejects_bad_resolution_and_norm():
    with pytest.raises(ConfigError, match="multiple of 8"):
        IBSUNet(20, 4)
    with pytest.raises(ConfigError, match="norm"):
        IBSUNet(16, 4, "layer")
    with pytest.raises(ConfigError, match="16"):
        IBSUNet(16, 4)(torch.zeros(1, 2, 8, 8, 8), torch.zeros(1), torch.zeros(1, 1, 8, 8, 8))


@pytest.mark.parametrize("norm", ["group", "batch", "none"])
def test_fresh_resnet_blocks_are_their_residual_conv(norm):
    torch.manual_seed(0)
    net = IBSUNet(16, 4, norm)
    blocks = [m for m in net.modules() if isinstance(m, ResnetBlock)]
    assert len(blocks) == 3 + 4 + 2 + 3  # scene encoder, down, middle, up
    for b in blocks:
        assert not b.conv2.weight.any() and not b.conv2.bias.any()
    b = blocks[5].eval()
    x = torch.randn(2, b.conv1.in_channels, 8, 8, 8)
    t = torch.randn(2, 16)
    torch.testing.assert_close(b(x, t), b.res(x))


def test_small_batch_conv_matches_torch_and_backpropagates():
    torch.manual_seed(0)
    ours = Conv3d(8, 8, 3, padding=1)
    ref = nn.Conv3d(8, 8, 3, padding=1)
    ref.load_state_dict(ours.state_dict())
    x = torch.randn(1, 8, 12, 12, 12, requires_grad=True)  # N C D H = 1152 <= 20480: torch's slow path
    torch.testing.assert_close(ours(x), ref(x), atol=1e-5, rtol=1e-5)
    ours(x).square().sum().backward()
    g_ours = ours.weight.grad.clone()
    ref(x).square().sum().backward()
    torch.testing.assert_close(g_ours, ref.weight.grad, atol=1e-3, rtol=1e-4)


@pytest.mark.parametrize("k", [1, 3])
def test_channels_last_conv_matches_torch_contiguous(k):
    # the samplers' CPU layout: 1x1x1 and 3x3x3 convs, above torch's small-input threshold (N C D H > 20480)
    torch.manual_seed(0)
    ours, ref = Conv3d(24, 8, k, padding=k // 2), nn.Conv3d(24, 8, k, padding=k // 2)
    ref.load_state_dict(ours.state_dict())
    x = torch.randn(1, 24, 32, 32, 32)
    y = ours.to(memory_format=torch.channels_last_3d)(x.contiguous(memory_format=torch.channels_last_3d))
    torch.testing.assert_close(y, ref(x), atol=1e-5, rtol=1e-5)


def test_sampling_layout_gives_the_contiguous_samples_and_restores_the_weights(monkeypatch, tmp_path):
    import cadgrasp.models.ibs_diffusion as ibs_diffusion

    torch.manual_seed(0)
    model = IBSDiffusion(small()).eval()
    weights = {n: p for n, p in model.named_parameters()}
    cond = (torch.rand(2, 1, 16, 16, 16, generator=torch.Generator().manual_seed(1)) < 0.1).float()
    assert ibs_diffusion.sampling_layout(torch.device("cpu")) == torch.channels_last_3d
    fast = model.sample(cond, "fast", 3, torch.Generator().manual_seed(7))
    # the parameters are the same objects, back in their layout: training and saving see no change
    assert all(p is weights[n] and p.is_contiguous() for n, p in model.named_parameters())
    assert fast.is_contiguous()
    monkeypatch.setattr(ibs_diffusion, "sampling_layout", lambda device: torch.contiguous_format)
    plain = model.sample(cond, "fast", 3, torch.Generator().manual_seed(7))
    # the same draws and arithmetic up to float rounding: at most a rare voxel at a projection threshold differs
    assert (fast != plain).float().mean() < 1e-3
    model.save_pretrained(tmp_path / "m")


def test_loss_in_the_trainers_channels_last_layout_matches_the_contiguous_one():
    import copy

    from cadgrasp.models.ibs_diffusion import weights_format
    from cadgrasp.training.ibs_task import IBSTask

    assert IBSTask().memory_format(torch.device("cpu")) == torch.channels_last_3d
    assert IBSTask().memory_format(torch.device("cuda")) is None
    torch.manual_seed(0)
    plain = IBSDiffusion(small(self_condition_prob=0.0, dropout=0.0))
    last = copy.deepcopy(plain).to(memory_format=torch.channels_last_3d)
    assert weights_format(plain) == torch.contiguous_format and weights_format(last) == torch.channels_last_3d
    target = toy_target(2, 16)
    cond = (torch.rand(2, 1, 16, 16, 16, generator=torch.Generator().manual_seed(1)) < 0.1).float()
    a = plain.loss_sums(target, cond, torch.Generator().manual_seed(3))
    b = last.loss_sums(target, cond, torch.Generator().manual_seed(3))
    for x, y in zip(a, b):
        torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-6)
    b[0].sum().backward()  # gradients reach the channels-last weights
    assert all(p.grad is not None for p in last.parameters() if p.dim() == 5)


# ---------------------------------------------------------------- schedule, step, projection


def test_log_snr_schedule():
    t = torch.linspace(0, 1, 101, dtype=torch.float64)
    lam = log_snr(t)
    a, s = alpha_sigma(lam)
    torch.testing.assert_close(a**2 + s**2, torch.ones_like(t))
    assert (lam[1:] < lam[:-1]).all()
    assert lam[0].item() == pytest.approx(-math.log(math.expm1(1e-4)), abs=1e-9)  # +9.21
    assert lam[0].item() == pytest.approx(9.21, abs=0.01) and lam[-1].item() == pytest.approx(-10.0, abs=1e-3)
    assert a[0] > 0.9999 and s[-1] > 0.9999


def test_time_grid_is_the_official_linspace():
    g = time_grid(50)
    assert len(g) == 51 and g[0] == 1.0 and g[-1] == 0.0
    assert np.allclose(np.diff(g), -0.02)


def test_ancestral_step_matches_the_official_formula():
    torch.manual_seed(1)
    x_t, x0, z = torch.randn(3, 2, 4, 4, 4, dtype=torch.float64).unbind(0)
    x_t, x0, z = x_t[None], x0[None], z[None]
    for t, s in [(1.0, 0.98), (0.6, 0.4), (0.3, 0.1)]:
        lt, ls = -math.log(math.expm1(1e-4 + 10 * t * t)), -math.log(math.expm1(1e-4 + 10 * s * s))
        a_t, a_s = math.sqrt(1 / (1 + math.exp(-lt))), math.sqrt(1 / (1 + math.exp(-ls)))
        s2_s = 1 / (1 + math.exp(ls))
        c = 1 - math.exp(lt - ls)
        mean = a_s * (x_t * (1 - c) / a_t + c * x0)
        expected = mean + math.sqrt(s2_s * c) * z
        torch.testing.assert_close(denoise_step(x_t, x0, t, s, 1.0, z), expected)
        # DDIM (eta 0): x_s = alpha_s x0 + sigma_s eps_hat
        s_t = math.sqrt(1 / (1 + math.exp(lt)))
        ddim = a_s * x0 + math.sqrt(s2_s) * (x_t - a_t * x0) / s_t
        torch.testing.assert_close(denoise_step(x_t, x0, t, s, 0.0), ddim)
    # the last step (s = 0) adds no noise
    torch.testing.assert_close(denoise_step(x_t, x0, 0.02, 0.0, 1.0, z), denoise_step(x_t, x0, 0.02, 0.0, 1.0, 5 * z))
    with pytest.raises(InputError, match="noise"):
        denoise_step(x_t, x0, 0.5, 0.4, 1.0)
    with pytest.raises(InputError, match="s < t"):
        denoise_step(x_t, x0, 0.4, 0.5)


def test_projection_rules():
    v = torch.tensor([-0.3, 0.0, 0.2, 0.49, 0.5, 1.2, 1.5, 1.6, 2.7, -1.8])
    x = v.view(1, 1, 10, 1, 1).expand(1, 2, 10, 10, 10).clone()

    def line(y: torch.Tensor, ch: int) -> torch.Tensor:
        return y[0, ch, :, 3, 7]

    c0 = torch.tensor([-1.0, 1, 1, 1, 1, 1, 1, 1, 1, -1])
    assert torch.equal(project_x0(x, 0.7), x) and torch.equal(project_x0(x, 0.9), x)
    mid = project_x0(x, 0.6)  # 0.5 <= t < 0.7: ch0 binarised, ch1 clipped
    assert torch.equal(line(mid, 0), c0) and torch.equal(line(mid, 1), v.clamp(-1, 2))
    low = project_x0(x, 0.5 - 1e-9)  # t < 0.5: ch1 snapped to -1 / +1 / +2
    assert torch.equal(line(low, 0), c0)
    assert torch.equal(line(low, 1), torch.tensor([-1.0, -1, -1, -1, 1, 1, 1, 2, 2, -1]))
    assert torch.equal(project_x0(x, 0.5), mid)


def test_budget_projection_keeps_the_top_voxels_and_the_contacts():
    g = torch.Generator().manual_seed(4)
    x = torch.randn(2, 2, 16, 16, 16, generator=g) - 4.0  # mostly below 0: the official rule keeps few voxels
    x[:, 1] = -1.0
    x[1, 1, 0, 0, 0], x[1, 1, 15, 15, 15] = 1.0, 2.0  # two contacts (other, thumb) of sample 1
    assert torch.equal(project_x0(x, 0.7, occupancy_budget=10), x)  # identity at high noise, as the official
    for t in (0.6, 0.3):
        out = project_x0(x, t, occupancy_budget=10)
        occ = out[:, 0] > 0
        for b in range(2):
            top = torch.zeros(16**3, dtype=torch.bool)
            top[x[b, 0].flatten().topk(10).indices] = True
            contact = (out[b, 1] > 0.5).flatten()
            assert torch.equal(occ[b].flatten(), top | contact)
        assert torch.equal(out[:, 1], project_x0(x, t)[:, 1])  # ch1 as the official rule
        assert set(out[:, 0].unique().tolist()) <= {-1.0, 1.0}
    assert project_x0(x, 0.3, occupancy_budget=10)[1, 0, 15, 15, 15] == 1.0  # a contact is on the surface
    assert (project_x0(x, 0.3)[:, 0] > 0).sum() < (project_x0(x, 0.3, occupancy_budget=10)[:, 0] > 0).sum()
    model = IBSDiffusion(small())
    model.unet = FixedX0(x[:1])
    out = model.sample(torch.zeros(1, 1, 16, 16, 16), "fast", 4, torch.Generator().manual_seed(0), occupancy_budget=10)
    assert torch.equal(out, project_x0(x[:1], 0.0, occupancy_budget=10))
    with pytest.raises(ConfigError, match="occupancy_budget"):
        model.sample(torch.zeros(1, 1, 16, 16, 16), "fast", 4, occupancy_budget=0)


# ---------------------------------------------------------------- config, loss, decode


def test_config_validation_and_round_trip():
    cfg = IBSDiffusionConfig(base_channels=8, mode="single_pass", loss_weights=(1.0, 0.0, 0.0))
    assert config_from_dict(IBSDiffusionConfig, config_to_dict(cfg)) == cfg
    for kw, field in [
        ({"resolution": 36}, "resolution"),
        ({"mode": "gan"}, "mode"),
        ({"norm": "layer"}, "norm"),
        ({"loss_weights": (0.4, 0.3)}, "loss_weights"),
        ({"self_condition_prob": 1.5}, "self_condition_prob"),
        ({"fast_steps": 0}, "fast_steps"),
        ({"fast_eta": -1.0}, "fast_eta"),
    ]:
        with pytest.raises(ConfigError, match=field):
            IBSDiffusionConfig(**kw)


def test_loss_is_the_official_weighting():
    target = toy_target(2, 8)
    pred = target + 0.5 * torch.randn(target.shape, generator=torch.Generator().manual_seed(0))
    out = ibs_loss(pred, target, (0.4, 0.3, 0.3))
    d1 = (pred[:, 1] - target[:, 1]) ** 2
    contact, thumb = target[:, 1] > 0, target[:, 1] > 1.5
    expected = 0.4 * ((pred - target) ** 2).mean() + 0.3 * d1[contact].mean() + 0.3 * d1[thumb].mean()
    torch.testing.assert_close(out["loss"], expected)
    none = ibs_loss(pred, -torch.ones_like(target), (0.4, 0.3, 0.3))  # no contact voxels: those terms are 0
    assert none["mse_contact"] == 0 and none["mse_thumb"] == 0


def test_decode_round_trips_a_sparse_ibs():
    ibs = SparseIBS(
        occupancy=np.array([5, 17, 300, 511]),
        other=np.array([17]),
        thumb=np.array([300]),
        T_table_ibs=np.eye(4),
        resolution=8,
    )
    x0 = torch.from_numpy(to_network_target(ibs))[None]
    model = IBSDiffusion(IBSDiffusionConfig(resolution=8, base_channels=2))
    vox = model.decode(x0)
    assert vox.occupancy.sum() == 4 and vox.other.flatten().nonzero().item() == 17
    (back,) = model.to_sparse_ibs(x0, torch.eye(4)[None])
    for k in ("occupancy", "other", "thumb"):
        assert np.array_equal(getattr(back, k), getattr(ibs, k))
    m = occupancy_metrics(vox, vox)
    assert all(torch.equal(v, torch.ones(1)) for v in m.values())


# ---------------------------------------------------------------- samplers


class FixedX0(nn.Module):
    """A denoiser that always predicts the same x0 (the known answer: the samplers end at its projection)."""

    def __init__(self, x0: torch.Tensor) -> None:
        super().__init__()
        self.x0 = x0

    def forward(self, x_t, lam, cond, self_cond=None):
        return self.x0.expand_as(x_t)


class TwoPointPosterior(nn.Module):
    """The exact E[x0 | x_t] of data x0 = a or b with probability 1/2 each (a toy distribution with a known answer)."""

    def __init__(self, a: torch.Tensor, b: torch.Tensor) -> None:
        super().__init__()
        self.a, self.b = a, b

    def forward(self, x_t, lam, cond, self_cond=None):
        alpha, sigma = alpha_sigma(lam.double())
        al, s2 = alpha.view(-1, 1, 1, 1, 1), (sigma**2).view(-1, 1, 1, 1, 1)
        x = x_t.double()
        la = -((x - al * self.a) ** 2).flatten(1).sum(1) / (2 * s2.flatten())
        lb = -((x - al * self.b) ** 2).flatten(1).sum(1) / (2 * s2.flatten())
        w = torch.sigmoid(la - lb).view(-1, 1, 1, 1, 1)
        return (w * self.a + (1 - w) * self.b).to(x_t.dtype)


@pytest.mark.parametrize("sampler,steps", [("ancestral", 50), ("fast", 4), ("fast", 8), ("fast", 2), ("fast", 1)])
def test_samplers_end_at_the_projection_of_a_fixed_prediction(sampler, steps):
    """Whatever the grid, a sample is in the label alphabet: 1 and 2 steps end above t = 0.5, where the loop's
    projection is not yet complete (finish_projection)."""
    model = IBSDiffusion(small())
    x0 = 1.7 * torch.randn(1, 2, 16, 16, 16, generator=torch.Generator().manual_seed(3))
    model.unet = FixedX0(x0)
    out = model.sample(torch.zeros(3, 1, 16, 16, 16), sampler, steps, torch.Generator().manual_seed(0))
    assert torch.equal(out, project_x0(x0, 0.0).expand(3, -1, -1, -1, -1))


@pytest.mark.parametrize("sampler,steps,eta", [("ancestral", 50, None), ("fast", 4, 0.0), ("fast", 6, 1.0)])
def test_samplers_draw_a_two_point_distribution(sampler, steps, eta):
    R = 8
    a, b = toy_target(1, R, 0).double(), toy_target(1, R, 2).double()
    model = IBSDiffusion(IBSDiffusionConfig(resolution=R, base_channels=2))
    model.unet = TwoPointPosterior(a, b)
    out = model.sample(torch.zeros(64, 1, R, R, R), sampler, steps, torch.Generator().manual_seed(0), eta).double()
    is_a = (out == a).flatten(1).all(1)
    is_b = (out == b).flatten(1).all(1)
    assert (is_a | is_b).all()  # every sample is one of the two data points, exactly
    assert 0.3 < is_a.float().mean() < 0.7  # and both modes are drawn (binomial(64, 1/2): 0.3..0.7 is > 4 sd)


def test_sampling_is_deterministic_with_a_seeded_generator():
    torch.manual_seed(0)
    model = IBSDiffusion(small())
    cond = (torch.rand(2, 1, 16, 16, 16, generator=torch.Generator().manual_seed(1)) < 0.1).float()
    for sampler, steps in (("ancestral", 3), ("fast", 3)):
        a = model.sample(cond, sampler, steps, torch.Generator().manual_seed(7))
        b = model.sample(cond, sampler, steps, torch.Generator().manual_seed(7))
        c = model.sample(cond, sampler, steps, torch.Generator().manual_seed(8))
        assert torch.equal(a, b) and not torch.equal(a, c)
        assert a.shape == (2, 2, 16, 16, 16)
        assert set(a[:, 0].unique().tolist()) <= {-1.0, 1.0} and set(a[:, 1].unique().tolist()) <= {-1.0, 1.0, 2.0}
    assert model.training  # restored after sampling
    with pytest.raises(ConfigError, match="sampler"):
        model.sample(cond, "ode")
    with pytest.raises(InputError, match="condition"):
        model.sample(torch.zeros(2, 1, 8, 8, 8))


class Recomputing(nn.Module):
    def __init__(self, unet: nn.Module) -> None:
        super().__init__()
        self.inner = unet

    def forward(self, x_t, lam, cond, self_cond=None):
        return self.inner(x_t, lam, cond, self_cond)


def test_samplers_reuse_the_observation_features_and_give_what_recomputing_them_gives():
    torch.manual_seed(0)
    model = IBSDiffusion(small()).eval()
    cond = (torch.rand(2, 1, 16, 16, 16, generator=torch.Generator().manual_seed(1)) < 0.1).float()
    calls = []
    model.unet.scene.register_forward_hook(lambda *a: calls.append(1))
    cached = model.sample(cond, "fast", 3, torch.Generator().manual_seed(7))
    assert len(calls) == 1  # once per call, not once per step
    model.unet = Recomputing(model.unet)  # not an IBSUNet: the sampler passes no features, they are recomputed
    torch.testing.assert_close(model.sample(cond, "fast", 3, torch.Generator().manual_seed(7)), cached, rtol=0, atol=0)


# ---------------------------------------------------------------- training


def train(model: IBSDiffusion, target: torch.Tensor, cond: torch.Tensor, steps: int, lr: float) -> list[float]:
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    g = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(steps):
        out = model.loss(target, cond, g)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        losses.append(out["loss"].item())
    return losses


@pytest.mark.slow
def test_tiny_set_overfit_and_both_samplers_recover_the_target():
    """One constant target (the known answer): the loss falls >= 5x in 60 steps and both samplers decode to it."""
    torch.manual_seed(0)
    model = IBSDiffusion(small(resolution=8, base_channels=4, dropout=0.0))
    target = toy_target(2, 8)
    cond = (target[:, :1] > 0).float()
    losses = train(model, target, cond, 60, 1e-2)
    first, last = np.mean(losses[:10]), np.mean(losses[-10:])
    assert last < first / 5, (first, last)
    for sampler, steps in (("ancestral", 50), ("fast", 4)):
        out = model.sample(cond, sampler, steps, torch.Generator().manual_seed(0))
        m = occupancy_metrics(model.decode(out), model.decode(target))
        assert (m["iou"] > 0.9).all() and (m["f1_thumb"] > 0.8).all(), (sampler, m)


@pytest.mark.slow
@pytest.mark.parametrize("full_res_skip", [True, False])
def test_samples_follow_their_condition_not_the_marginal(full_res_skip):
    """Targets that differ per sample (planes at four depths, each with its own condition grid): a model that
    ignored its inputs and learnt the mean target, as a constant-target overfit allows, fails here. Each sample
    must decode to its own plane (IoU > 0.8) and not to its neighbour's."""
    torch.manual_seed(0)
    R = 8
    model = IBSDiffusion(small(resolution=R, base_channels=4, dropout=0.0, full_res_skip=full_res_skip))
    target = torch.cat([toy_target(1, R, shift) for shift in (-3, -1, 1, 3)])
    cond = torch.roll((target[:, :1] > 0).float(), 1, dims=2)  # the observed points one voxel beside the IBS
    train(model, target, cond, 60, 1e-2)
    out = model.decode(model.sample(cond, "fast", 4, torch.Generator().manual_seed(0)))
    truth = model.decode(target)
    own = occupancy_metrics(out, truth)["iou"]
    other = occupancy_metrics(out, model.decode(torch.roll(target, 1, dims=0)))["iou"]
    assert (own > 0.8).all() and (other < 0.2).all(), (own, other)


def test_full_res_skip_is_a_config_switch_with_the_official_default(tmp_path):
    assert IBSDiffusionConfig().full_res_skip is False and TASK.presets["cpu"][0].full_res_skip is True
    official, skip = IBSUNet(16, 4), IBSUNet(16, 4, full_res_skip=True)
    assert official.up0 is None and isinstance(skip.up0, ResnetBlock)
    model = IBSDiffusion(small(resolution=8, full_res_skip=True))
    model.save_pretrained(tmp_path / "m")
    assert PretrainedModel.from_pretrained(tmp_path / "m").config.full_res_skip is True


def test_skip_preconditioning_copies_x_t_at_low_noise_and_is_mu_plus_s_f_at_high_noise():
    """x0_hat = mu + c_skip (x_t - alpha mu) + c_out F: checked against the formula with the UNet's own output, and
    its limits: at t = 0.01 an untrained model already returns ~x_t / alpha (the official parameterization does
    not), at t = 1 mu + s F."""
    torch.manual_seed(0)
    cfg = small(resolution=8, base_channels=4, dropout=0.0, preconditioning="skip")
    model = IBSDiffusion(cfg).eval()
    target = toy_target(2, 8)
    cond = (target[:, :1] > 0).float()
    with torch.no_grad():
        for t in (0.01, 0.5, 1.0):
            lam = log_snr(torch.full((2,), t))
            a, s = (float(v[0]) for v in alpha_sigma(lam))
            x_t = a * target + s * torch.randn_like(target)
            F = model.unet(x_t, lam, cond)
            mu, sd = cfg.data_mean, cfg.data_std
            den = math.sqrt(a * a * sd * sd + s * s)
            expect = mu + a * sd * sd / den**2 * (x_t - a * mu) + s * sd / den * F
            torch.testing.assert_close(model(x_t, lam, cond), expect, rtol=1e-5, atol=1e-5)
        lam = log_snr(torch.full((2,), 0.01))
        a, s = (float(v[0]) for v in alpha_sigma(lam))
        x_t = a * target + s * torch.randn_like(target)
        low = model.decode(project_x0(model(x_t, lam, cond), 0.0))
        assert (occupancy_metrics(low, model.decode(target))["iou"] > 0.99).all()
        official = IBSDiffusion(small(resolution=8, base_channels=4, dropout=0.0)).eval()
        assert (occupancy_metrics(official.decode(official(x_t, lam, cond)), model.decode(target))["iou"] < 0.9).all()
    with pytest.raises(ConfigError, match="preconditioning"):
        small(preconditioning="edm")
    with pytest.raises(ConfigError, match="data_std"):
        small(data_std=0.0)


@pytest.mark.slow
def test_skip_preconditioning_trains_and_samples():
    torch.manual_seed(0)
    model = IBSDiffusion(small(resolution=8, base_channels=4, dropout=0.0, preconditioning="skip"))
    target = torch.cat([toy_target(1, 8, shift) for shift in (-3, -1, 1, 3)])
    cond = torch.roll((target[:, :1] > 0).float(), 1, dims=2)
    train(model, target, cond, 60, 1e-2)
    out = model.decode(model.sample(cond, "fast", 4, torch.Generator().manual_seed(0)))
    own = occupancy_metrics(out, model.decode(target))["iou"]
    assert (own > 0.8).all(), own


@pytest.mark.slow
def test_single_pass_variant_trains():
    torch.manual_seed(0)
    model = IBSDiffusion(small(resolution=8, base_channels=4, dropout=0.0, mode="single_pass"))
    target = toy_target(2, 8)
    cond = (target[:, :1] > 0).float()
    losses = train(model, target, cond, 60, 1e-2)
    assert np.mean(losses[-5:]) < np.mean(losses[:5]) / 5
    out = model.sample(cond, "ancestral")  # one pass whatever the sampler
    m = occupancy_metrics(model.decode(out), model.decode(target))
    assert (m["iou"] > 0.8).all(), m


def test_norm_none_trains_as_well():
    """The normalisation-free UNet (a CPU option) is stable on the same toy at a smaller step."""
    torch.manual_seed(0)
    model = IBSDiffusion(small(resolution=8, base_channels=4, dropout=0.0, norm="none"))
    target = toy_target(2, 8)
    losses = train(model, target, (target[:, :1] > 0).float(), 40, 1e-3)
    assert np.isfinite(losses).all() and np.mean(losses[-5:]) < np.mean(losses[:5])


def test_self_conditioning_probability_is_honoured():
    calls = []
    model = IBSDiffusion(small(self_condition_prob=1.0))

    class Spy(nn.Module):
        def __init__(self, inner: nn.Module) -> None:
            super().__init__()
            self.inner = inner

        def forward(self, x_t, lam, cond, self_cond=None):
            calls.append(self_cond is not None)
            return self.inner(x_t, lam, cond, self_cond)

    model.unet = Spy(model.unet)
    target = toy_target(2, 16)
    model.loss(target, torch.zeros(2, 1, 16, 16, 16))
    assert calls == [False, True]  # a no-grad first pass, then the pass fed with its prediction
    calls.clear()
    model.config = small(self_condition_prob=0.0)
    model.loss(target, torch.zeros(2, 1, 16, 16, 16))
    assert calls == [False]


def test_save_load_round_trip_gives_identical_outputs(tmp_path):
    torch.manual_seed(0)
    model = IBSDiffusion(small(resolution=8, base_channels=4))
    cond = (torch.rand(2, 1, 8, 8, 8, generator=torch.Generator().manual_seed(2)) < 0.2).float()
    a = model.sample(cond, "fast", 3, torch.Generator().manual_seed(5))
    model.save_pretrained(tmp_path / "m")
    back = PretrainedModel.from_pretrained(tmp_path / "m")
    assert isinstance(back, IBSDiffusion) and back.config == model.config
    assert torch.equal(back.sample(cond, "fast", 3, torch.Generator().manual_seed(5)), a)
    x, lam = torch.randn(2, 2, 8, 8, 8), torch.tensor([1.0, -3.0])
    torch.testing.assert_close(back.eval()(x, lam, cond), model.eval()(x, lam, cond), rtol=0, atol=0)


# ---------------------------------------------------------------- training task


def test_task_collates_items_into_one_batch_of_ibs():
    items = [
        {
            "target": toy_target(3, 8),
            "condition": torch.zeros(3, 1, 8, 8, 8),
            "T_table_ibs": torch.eye(4).repeat(3, 1, 1),
            "view": torch.tensor(0),
        }
        for _ in range(2)
    ]
    batch = TASK.collate(items)
    assert batch["target"].shape == (6, 2, 8, 8, 8) and batch["condition"].shape == (6, 1, 8, 8, 8)
    assert set(TASK.presets) >= {"ci", "cpu", "gpu"}
    model = TASK.build_model(small(resolution=16, base_channels=2))
    with pytest.raises(InputError, match="dataset's IBS grid is 8.*model's is 16"):
        TASK.loss(model, batch)
    loss = TASK.loss(TASK.build_model(small(resolution=8, base_channels=2)), batch)
    assert set(loss) == {"loss", "mse_all", "mse_contact", "mse_thumb", "ibs"} and loss["loss"].requires_grad
    assert loss["ibs"] == 6  # the loss weight: IBS in the batch


@pytest.fixture(scope="module")
def ibs_root(tmp_path_factory, box_scene, box_grasps):
    """The bundled box scene, its LEAP grasp turned by 0/90/180/270 deg about z, 2 views, IBS labels."""
    r = tmp_path_factory.mktemp("ibs_diffusion")
    shutil.copy(BOX_SCENE, r / "box_scene.json")
    g = box_grasps["leap"].subset(np.zeros(4, dtype=int))
    for k in range(4):
        c, s = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
        Rz = np.eye(4)
        Rz[:2, :2] = [[c, -s], [s, c]]
        g.T_table_wrist[k] = Rz @ g.T_table_wrist[k]
    save_grasps(g, DatasetLayout(r).grasps("box_scene"))
    render_scenes(r, RenderConfig(views=2, size=(160, 120), backend="raycast"))
    with torch_threads(1):
        compute_dataset_ibs(r, IBSDatasetConfig(views="all"))
    return r


@pytest.mark.slow
def test_ci_preset_trains_end_to_end(ibs_root, tmp_path):
    summary = train_run(TASK, ibs_root, "ci", tmp_path / "run")
    assert summary["steps"] == TASK.presets["ci"][2].steps
    model = PretrainedModel.from_pretrained(tmp_path / "run")
    assert isinstance(model, IBSDiffusion)
    ds = TASK.build_dataset(ibs_root, TASK.presets["ci"][1], None)
    cond = ds.sample(0)["condition"][:1]
    out = model.sample(cond, "fast", generator=torch.Generator().manual_seed(0))
    assert out.shape == (1, 2, 40, 40, 40)
    (ibs,) = model.to_sparse_ibs(out, ds.sample(0)["T_table_ibs"][:1])
    assert ibs.resolution == 40


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_training_step_and_samplers_match_cpu_shapes():
    torch.manual_seed(0)
    model = IBSDiffusion(small(resolution=16, base_channels=8)).cuda()
    target = toy_target(2, 16).cuda()
    cond = (target[:, :1] > 0).float()
    with torch.autocast("cuda", torch.bfloat16):
        out = model.loss(target, cond)
    out["loss"].backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())
    g = torch.Generator("cuda").manual_seed(0)
    for sampler in ("ancestral", "fast"):
        x = model.sample(cond, sampler, generator=g)
        assert x.shape == (2, 2, 16, 16, 16) and x.device.type == "cuda"
