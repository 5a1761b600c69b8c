"""IBS occupancy diffusion (paper section 3.3; official details in the reference, section 4).

Continuous-time x0-prediction on the log-SNR schedule of LAS-Diffusion:

    lambda(t) = -log(expm1(1e-4 + 10 t^2)),   alpha = sqrt(sigmoid(lambda)),   sigma = sqrt(sigmoid(-lambda)),
    x_t = alpha x0 + sigma eps,   t ~ U(0, 1)   (lambda(0) = +9.21, lambda(1) = -10.0; alpha^2 + sigma^2 = 1)

x0 is the official network target (2, R, R, R) (``cadgrasp.ibs.encoding.to_network_target``): ch0 +1 IBS
surface / -1; ch1 -1, +1 other-finger contact, +2 thumb contact. The condition is the (1, R, R, R) grid of the
view's cloud in the IBS frame. Training: self-conditioning with probability 0.5 (a no-grad first pass fed as
2 extra input channels, else zeros) and the official loss 0.4 MSE(all) + 0.3 MSE(ch1 | contact) + 0.3 MSE(ch1 |
thumb). EMA is the trainer's.

Samplers (both start from N(0, I) and use the official projection of x0_hat, never self-conditioning feedback):

* ``"ancestral"``: the official 50-step ancestral DDPM on t = linspace(1, 0, 51);
* ``"fast"``: the same update generalised by eta (DDIM for eta = 0, the ancestral step for eta = 1) on a
  respaced grid of few steps;
* ``"template"`` (departure, models with a hand prior only): SDEdit (Meng et al. 2022) from the template bisector
  (:func:`cadgrasp.ibs.prior.template_bisector`): its encoding noised to ``template_start_t``, then the fast
  update to 0, with an occupancy budget of the template's own size. The official samplers start from pure noise,
  where the CPU-trained model's x0_hat is below 0 almost everywhere and the sign rule empties the surface
  (docs/stage1.md).

Departure: a sampler returns the (projected) x0_hat of its last step, the point the official chain's last
mean alpha_0 ((1 - c) x_t / alpha_t + c x0_hat) blends towards (c = 0.98 there), so every sample lies in the
label alphabet; decoding agrees with the official output except where that 2 % blend crosses a threshold.

``mode = "single_pass"`` (the ablation row): the same UNet predicts x0 from the condition alone (x_t = 0,
lambda = lambda(1)) in one pass, trained with the same loss.

Speed: on the CPU the samplers run the UNet in the channels-last 3-D layout (weights converted for the call and
restored after it, inputs made in it): oneDNN's 3-D convolutions with this few channels are 1.3-1.5x faster so
(width 8, 40^3, one forward: 0.144 -> 0.095 s on 1 thread, 0.101 -> 0.077 s on 2; AMD EPYC, torch 2.13). The
arithmetic is the same up to float rounding (mean |x0_hat| agreed to 3e-6).
"""

import contextlib
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from jaxtyping import Bool, Float
from torch import Tensor

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.ibs.encoding import decode_channels, from_network_output
from cadgrasp.ibs.grid import IBSGrid
from cadgrasp.ibs.prior import (
    LEAP_MEAN_Q,
    LEAP_MEAN_ROOT_IN_IBS_M,
    PRIOR_CHANNELS,
    hand_template_fields,
    hand_template_grid,
    template_bisector,
)
from cadgrasp.models.ibs_unet import NORMS, IBSUNet
from cadgrasp.models.pretrained import PretrainedModel
from cadgrasp.structures import IBS_EXTENT_M, IBS_RESOLUTION, SparseIBS

MODES = ("diffusion", "single_pass")
PRECONDITIONINGS = ("none", "skip")
SAMPLERS = ("ancestral", "fast", "template")
LOGSNR_SHIFT, LOGSNR_SCALE = 1e-4, 10.0
PROJECT_OCCUPANCY_T, PROJECT_CONTACT_T = 0.7, 0.5
"""Projection of x0_hat in sampling: ch0 binarised below t = 0.7; ch1 clipped to [-1, 2] below 0.7 and
snapped to {-1, 1, 2} below 0.5 (official ``sample_based_on_scene``)."""


def log_snr(t: Tensor) -> Tensor:
    """lambda(t) = -log(expm1(1e-4 + 10 t^2)) for t in [0, 1] (same shape as t)."""
    return -torch.log(torch.expm1(LOGSNR_SHIFT + LOGSNR_SCALE * t.double() ** 2)).to(t.dtype)


def alpha_sigma(lam: Tensor) -> tuple[Tensor, Tensor]:
    """(alpha, sigma) = (sqrt(sigmoid(lambda)), sqrt(sigmoid(-lambda))); alpha^2 + sigma^2 = 1."""
    return torch.sigmoid(lam).sqrt(), torch.sigmoid(-lam).sqrt()


def project_x0(
    x0: Float[Tensor, "B 2 R R R"], t: float, occupancy_budget: int | Tensor | None = None
) -> Float[Tensor, "B 2 R R R"]:
    """The official projection of x0_hat at time t (identity for t >= 0.7).

    ``occupancy_budget`` (not official; None = the official rule): ch0 becomes +1 on the ``occupancy_budget``
    voxels of largest x0_hat (and on the voxels ch1 marks as contact), instead of where x0_hat > 0. An
    under-trained model's x0_hat is an under-confident average, below 0 almost everywhere at high noise, so the
    official sign rule empties the surface there and the sample ends a few hundred voxels large against the
    labels' ~3,000; the budget keeps the voxels the model ranks highest (docs/stage1.md measures both). A (B,)
    integer tensor gives each sample its own budget."""
    if t >= PROJECT_OCCUPANCY_T:
        return x0
    c1 = x0[:, 1]
    if t < PROJECT_CONTACT_T:
        c1 = torch.where(c1 < 0.5, -1.0, torch.where(c1 > 1.5, 2.0, 1.0))
    else:
        c1 = c1.clamp(-1.0, 2.0)
    if occupancy_budget is None:
        occupied = x0[:, 0] >= 0
    else:
        flat = x0[:, 0].flatten(1)
        if isinstance(occupancy_budget, Tensor):
            k = occupancy_budget.to(device=flat.device, dtype=torch.long).reshape(-1, 1)
            order = flat.argsort(dim=1, descending=True)
            ranks = torch.empty_like(order).scatter_(
                1, order, torch.arange(flat.shape[1], device=flat.device).expand_as(order)
            )
            top = ranks < k
        else:
            k = min(int(occupancy_budget), flat.shape[1])
            top = torch.zeros_like(flat, dtype=torch.bool).scatter_(1, flat.topk(k, dim=1).indices, True)
        occupied = top.view_as(x0[:, 0]) | (c1 > 0.5)
    c0 = torch.where(occupied, 1.0, -1.0)
    return torch.stack([c0, c1], 1).to(x0.dtype)


def finish_projection(
    x0: Float[Tensor, "B 2 R R R"], t_last: float, occupancy_budget: int | Tensor | None = None
) -> Float[Tensor, "B 2 R R R"]:
    """A sample's last x0_hat (projected at ``t_last``) completed to the label alphabet: what the projection at
    t = 0 would add. Nothing after a last step below 0.5 (the official grids'); ch1 snapped after one in [0.5,
    0.7) (ch0 is already binary, and re-ranking a binary ch0 under a budget would drop voxels); the whole
    projection after one at t >= 0.7 (a 1-step sampler)."""
    if t_last < PROJECT_CONTACT_T:
        return x0
    if t_last >= PROJECT_OCCUPANCY_T:
        return project_x0(x0, 0.0, occupancy_budget)
    c1 = x0[:, 1]
    c1 = torch.where(c1 < 0.5, -1.0, torch.where(c1 > 1.5, 2.0, 1.0))
    return torch.stack([x0[:, 0], c1], 1).to(x0.dtype)


def sampling_layout(device: torch.device) -> torch.memory_format:
    """The memory layout the samplers run the UNet in: channels-last 3-D on the CPU (module docstring), else
    PyTorch's default."""
    return torch.channels_last_3d if device.type == "cpu" else torch.contiguous_format


def weights_format(module: torch.nn.Module) -> torch.memory_format:
    """Channels-last 3-D when ``module``'s 5-D weights are stored so (the trainer's CPU layout), else contiguous.
    Only a weight that is not also contiguous decides (a 1x1x1 kernel with one input channel is both)."""
    telling = [p for p in module.parameters() if p.dim() == 5 and not p.is_contiguous()]
    if telling and all(p.is_contiguous(memory_format=torch.channels_last_3d) for p in telling):
        return torch.channels_last_3d
    return torch.contiguous_format


@contextlib.contextmanager
def weights_layout(module: torch.nn.Module, fmt: torch.memory_format):
    """``module``'s 5-D weights in layout ``fmt`` inside the block, as they were after it (training and saving see
    their own layout; the parameters stay the same objects)."""
    convs = [p for p in module.parameters() if p.dim() == 5]
    if fmt == torch.contiguous_format or not convs or all(p.is_contiguous(memory_format=fmt) for p in convs):
        yield
        return
    before = [p.is_contiguous() for p in convs]
    module.to(memory_format=fmt)
    try:
        yield
    finally:
        for p, was in zip(convs, before):
            if was:
                p.data = p.data.contiguous()


def denoise_step(
    x_t: Float[Tensor, "B X R R R"],
    x0: Float[Tensor, "B X R R R"],
    t: float,
    s: float,
    eta: float = 1.0,
    noise: Float[Tensor, "B X R R R"] | None = None,
) -> Float[Tensor, "B X R R R"]:
    """x_s (s < t) from x_t and the prediction x0_hat.

    With c = 1 - exp(lambda_t - lambda_s) the ancestral posterior is N(alpha_s ((1 - c) x_t / alpha_t + c x0),
    sigma_s^2 c); written through eps_hat = (x_t - alpha_t x0) / sigma_t it is
    x_s = alpha_s x0 + sqrt(sigma_s^2 - v) eps_hat + sqrt(v) z with v = eta^2 sigma_s^2 c: eta = 1 the ancestral
    step, eta = 0 DDIM. No noise at s = 0 (the official last step is deterministic)."""
    if not 0.0 <= s < t <= 1.0:
        raise InputError(f"denoise_step needs 0 <= s < t <= 1, got t = {t}, s = {s}")
    lt, ls = log_snr(torch.tensor([t, s], dtype=torch.float64))
    a_t, s_t = alpha_sigma(lt)
    a_s, s_s = alpha_sigma(ls)
    c = -torch.expm1(lt - ls)
    v = eta**2 * s_s**2 * c
    eps = (x_t - a_t.item() * x0) / s_t.item()
    x_s = a_s.item() * x0 + (s_s**2 - v).clamp_min(0).sqrt().item() * eps
    if s > 0 and v > 0:
        if noise is None:
            raise InputError("denoise_step with s > 0 and eta > 0 needs a noise tensor")
        x_s = x_s + v.sqrt().item() * noise
    return x_s


def time_grid(steps: int) -> list[float]:
    """t = linspace(1, 0, steps + 1) (the official grid for 50 steps)."""
    return np.linspace(1.0, 0.0, steps + 1).tolist()


class IBSVoxels(NamedTuple):
    """Decoded IBS samples: boolean grids (B, R, R, R), voxel (i, j, k) as ``cadgrasp.ibs.grid``."""

    occupancy: Tensor
    other: Tensor
    thumb: Tensor


@dataclass(frozen=True)
class IBSDiffusionConfig:
    resolution: int = IBS_RESOLUTION
    """Voxels per axis R of the target and condition grids (the label grid; a multiple of 8)."""
    extent_m: float = IBS_EXTENT_M
    """Edge of the IBS cube [m] (the label grid's; used by ``to_sparse_ibs``)."""
    base_channels: int = 8
    """UNet width C (channels C, 2C, 4C, 8C per level): 8 is the CPU default (1.16 M parameters); the paper's 32
    has 18.5 M and 16x the compute per pass."""
    norm: str = "group"
    """UNet normalisation: "group" (official, min(C, 32) groups), "batch" or "none"."""
    full_res_skip: bool = False
    """Departure (the CPU preset's choice): an up block at full resolution that also takes the skip h0 and the
    scene feature s0, which the official up path never uses. Without it the 40^3 detail passes through the 20^3
    level only; at width 8 the model then did not learn even to copy x_t at low noise in hundreds of steps
    (IoU 0.04 after 50 low-noise steps on two IBS, 0.75 with it; ``docs/stage1.md``)."""
    hand_prior: str | None = None
    """Departure (the CPU preset's choice; None: official): the hand whose template (``hand_prior_q`` at
    ``hand_prior_root_m``) gives the condition three distance channels (:mod:`cadgrasp.ibs.prior`): the scene's,
    the template hand's and their difference, whose zero level is the template bisector (IoU 0.147 with the true
    IBS on ``data/test`` by itself). The model learns how the grasp's IBS departs from it."""
    hand_prior_root_m: tuple[float, ...] = LEAP_MEAN_ROOT_IN_IBS_M
    """Template root position in the IBS frame [m] (default: the median of ``data/train``'s LEAP grasps)."""
    hand_prior_q: tuple[float, ...] = LEAP_MEAN_Q
    """Template joints [rad] in the hand spec's order (default: the mean of ``data/train``'s LEAP grasps)."""
    prior_cap_voxels: int = 8
    """The prior's distances are capped at this many voxels (8: 4 cm at 5 mm)."""
    dropout: float = 0.1
    """Dropout before each ResnetBlock's second conv (official 0.1)."""
    mode: str = "diffusion"
    """"diffusion" (the paper) or "single_pass" (ablation: x0 from the condition in one UNet pass)."""
    self_condition_prob: float = 0.5
    """Training probability of a self-conditioning first pass (official 0.5)."""
    loss_weights: tuple[float, ...] = (0.4, 0.3, 0.3)
    """Weights of MSE over all voxels, of ch1 on contact voxels (x0_ch1 > 0), of ch1 on thumb voxels (> 1.5)."""
    sample_steps: int = 50
    """Steps of the reference ancestral sampler (official 50)."""
    fast_steps: int = 4
    """Steps of the fast sampler (t = 1, 0.75, 0.5, 0.25 -> 0: two of them under the full projection)."""
    fast_eta: float = 0.0
    """Fast sampler's eta: 0 = DDIM (deterministic after the initial noise), 1 = ancestral."""
    template_start_t: float = 0.4
    """Time the "template" sampler starts at (x_t = alpha_t template + sigma_t noise; alpha = 0.45 at 0.4). Chosen
    by ``bench main`` on ``data/train`` scenes (0.3 and 0.4 ahead of 0.5; docs/stage1.md)."""
    template_steps: int = 1
    """Steps of the "template" sampler from ``template_start_t`` to 0 (1: one UNet pass)."""
    preconditioning: str = "none"
    """"none" (official): the UNet's output is x0_hat. "skip" (departure, Karras et al. 2022's preconditioning in
    variance-preserving form): x0_hat = mu + c_skip (x_t - alpha mu) + c_out F, c_skip = alpha s^2 / (alpha^2 s^2
    + sigma^2), c_out = sigma s / sqrt(alpha^2 s^2 + sigma^2), s = ``data_std``, mu = ``data_mean``: at low noise
    x0_hat is x_t / alpha whatever F says, at high noise mu + s F, so the network learns only what x_t does not
    already say. The official parameterization left the CPU-trained model unable to copy x_t: at t = 0.05 its
    x0_hat averaged -0.28 on the label's occupied voxels (+1). "skip" fixes that by construction but did not
    make samples better in 300 CPU steps (docs/stage1.md): off in every preset."""
    data_mean: float = -1.0
    """mu of "skip": the background value of both channels (95 % of voxels are empty)."""
    data_std: float = 0.5
    """s of "skip": about the spread of (x0 - mu) over the label voxels (ch0: 2 on ~5 %, i.e. 0.44)."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError("IBSDiffusionConfig", name, getattr(self, name), why)

        for name in ("resolution", "base_channels", "sample_steps", "fast_steps", "template_steps", "prior_cap_voxels"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise bad(name, "must be an integer >= 1")
        if self.resolution < 8 or self.resolution % 8:
            raise bad("resolution", "must be a multiple of 8 (the UNet's 4 levels R .. R/8; default 40)")
        if not (math.isfinite(self.extent_m) and self.extent_m > 0):
            raise bad("extent_m", "must be a positive length [m] (default 0.2)")
        if self.norm not in NORMS:
            raise bad("norm", f"use one of {', '.join(NORMS)}")
        if not isinstance(self.full_res_skip, bool):
            raise bad("full_res_skip", "must be true or false")
        if self.hand_prior is not None and not (isinstance(self.hand_prior, str) and self.hand_prior):
            raise bad("hand_prior", "must be a registered hand name (e.g. leap) or None")
        for name, n in (("hand_prior_root_m", 3), ("hand_prior_q", None)):
            v = tuple(float(x) for x in getattr(self, name))
            if (n is not None and len(v) != n) or not v or not all(math.isfinite(x) for x in v):
                raise bad(name, f"must be {n or 'one or more'} finite numbers")
            object.__setattr__(self, name, v)
        if self.mode not in MODES:
            raise bad("mode", f"use one of {', '.join(MODES)}")
        if not 0.0 <= self.dropout < 1.0:
            raise bad("dropout", "must be in [0, 1)")
        if not 0.0 <= self.self_condition_prob <= 1.0:
            raise bad("self_condition_prob", "must be in [0, 1] (official 0.5)")
        w = tuple(float(x) for x in self.loss_weights)
        if len(w) != 3 or not all(math.isfinite(x) and x >= 0 for x in w) or sum(w) <= 0:
            raise bad("loss_weights", "must be 3 finite weights >= 0, not all 0 (official 0.4, 0.3, 0.3)")
        object.__setattr__(self, "loss_weights", w)
        if not 0.0 <= self.fast_eta <= 1.0:
            raise bad("fast_eta", "must be in [0, 1] (0 DDIM, 1 ancestral)")
        if not 0.0 < self.template_start_t <= 1.0:
            raise bad("template_start_t", "must be in (0, 1] (default 0.4)")
        if self.preconditioning not in PRECONDITIONINGS:
            raise bad("preconditioning", f"use one of {', '.join(PRECONDITIONINGS)}")
        if not math.isfinite(self.data_mean):
            raise bad("data_mean", "must be finite")
        if not (math.isfinite(self.data_std) and self.data_std > 0):
            raise bad("data_std", "must be > 0")


def ibs_loss_sums(
    pred: Float[Tensor, "B 2 R R R"], target: Float[Tensor, "B 2 R R R"]
) -> tuple[Float[Tensor, " 3"], Float[Tensor, " 3"]]:
    """(sums, counts) of the three squared-error terms: over all voxels of both channels, over ch1 on contact
    voxels (x0_ch1 > 0), over ch1 on thumb voxels (> 1.5). Sums add over IBS, so a loss over several groups of
    IBS (one per sample, or one per data-parallel rank) is their sums over the total counts (float32)."""
    pred, target = pred.float(), target.float()
    d = (pred - target).square()
    d1, t1 = d[:, 1], target[:, 1]
    contact, thumb = t1 > 0, t1 > 1.5
    sums = torch.stack([d.sum(), (d1 * contact).sum(), (d1 * thumb).sum()])
    counts = torch.stack([torch.tensor(float(d.numel()), device=d.device), contact.sum().float(), thumb.sum().float()])
    return sums, counts


def combine_ibs_loss(
    sums: Float[Tensor, " 3"], denominators: Float[Tensor, " 3"], weights: tuple[float, float, float]
) -> dict[str, Tensor]:
    """The weighted loss ``sum_k w_k sums_k / denominators_k`` (key "loss") and its three terms (detached)."""
    terms = sums / denominators.to(sums)
    loss = weights[0] * terms[0] + weights[1] * terms[1] + weights[2] * terms[2]
    return {
        "loss": loss,
        "mse_all": terms[0].detach(),
        "mse_contact": terms[1].detach(),
        "mse_thumb": terms[2].detach(),
    }


def ibs_loss(
    pred: Float[Tensor, "B 2 R R R"], target: Float[Tensor, "B 2 R R R"], weights: tuple[float, float, float]
) -> dict[str, Tensor]:
    """The official weighted x0 loss (masked means over the whole batch); an empty contact / thumb set
    contributes 0."""
    sums, counts = ibs_loss_sums(pred, target)
    return combine_ibs_loss(sums, counts.clamp_min(1), weights)


class IBSDiffusion(PretrainedModel):
    """Conditional IBS generator: observation grid (B, 1, R, R, R) -> IBS target grid (B, 2, R, R, R)."""

    kind = "ibs_diffusion"
    config_class = IBSDiffusionConfig

    def __init__(self, config: IBSDiffusionConfig | None = None) -> None:
        super().__init__(config or IBSDiffusionConfig())
        cfg = self.config
        hand_grid = None
        if cfg.hand_prior is not None:
            grid = IBSGrid(cfg.resolution, cfg.extent_m)
            template = hand_template_grid(cfg.hand_prior, cfg.hand_prior_root_m, cfg.hand_prior_q, grid)
            hand_grid = torch.from_numpy(template)
        self.unet = IBSUNet(
            cfg.resolution,
            cfg.base_channels,
            cfg.norm,
            cfg.dropout,
            full_res_skip=cfg.full_res_skip,
            hand_grid=hand_grid,
            prior_cap=cfg.prior_cap_voxels,
        )

    @property
    def grid(self) -> IBSGrid:
        return IBSGrid(self.config.resolution, self.config.extent_m)

    def forward(
        self,
        x_t: Float[Tensor, "B 2 R R R"],
        lam: Float[Tensor, " B"],
        condition: Float[Tensor, "B 1 R R R"],
        self_cond: Float[Tensor, "B 2 R R R"] | None = None,
        scene_features: list[Tensor] | None = None,
    ) -> Float[Tensor, "B 2 R R R"]:
        """x0_hat from x_t at log-SNR ``lam``: the UNet's output, or with "skip" preconditioning its mix with x_t
        (config docs). ``scene_features``: the UNet's, for a sampler that computes them once."""
        cfg = self.config
        kw = {} if scene_features is None else {"scene_features": scene_features}
        if cfg.preconditioning == "none":
            return self.unet(x_t, lam, condition, self_cond, **kw)
        a, s = (v.view(-1, 1, 1, 1, 1).to(x_t.dtype) for v in alpha_sigma(lam))
        mu, sd = cfg.data_mean, cfg.data_std
        den = (a * a * sd * sd + s * s).sqrt()
        c_skip, c_out = a * sd * sd / den.square(), s * sd / den
        return mu + c_skip * (x_t - a * mu) + c_out * self.unet(x_t, lam, condition, self_cond, **kw)

    def adapt_init_state(self, state: dict[str, Tensor]) -> dict[str, Tensor]:
        """Another IBS model's weights fitted to this one where only the hand prior differs (``train --init``): a
        model without the prior gains zero stem weights for the prior's channels, so the fine-tune starts from
        exactly its outputs, and this model's template grid; other mismatches are left to ``load_state_dict``."""
        own, out = self.state_dict(), dict(state)
        stem, grid = "unet.scene.stem.weight", "unet.scene.hand_grid"
        if stem in out and stem in own and out[stem].shape[1] == 1 and own[stem].shape[1] == 1 + PRIOR_CHANNELS:
            w = torch.zeros_like(own[stem])
            w[:, :1] = out[stem].to(w)
            out[stem] = w
        if grid in own and grid not in out:
            out[grid] = own[grid]
        return out

    def predict_single_pass(self, condition: Float[Tensor, "B 1 R R R"]) -> Float[Tensor, "B 2 R R R"]:
        """The single-pass ablation's x0_hat: x_t = 0 at lambda(1), no self-condition."""
        B, R = condition.shape[0], condition.shape[-1]
        x = torch.zeros(B, 2, R, R, R, device=condition.device, dtype=condition.dtype)
        lam = log_snr(torch.ones(B, device=condition.device, dtype=condition.dtype))
        return self(x, lam, condition)

    def _check(self, condition: Tensor, target: Tensor | None = None) -> None:
        R = self.config.resolution
        if condition.ndim != 5 or tuple(condition.shape[1:]) != (1, R, R, R):
            raise InputError(
                f"condition must be (B, 1, {R}, {R}, {R}) for this model (resolution {R}), got "
                f"{tuple(condition.shape)}; flatten (items, M) into B and use labels on the model's grid"
            )
        if target is not None and tuple(target.shape) != (condition.shape[0], 2, R, R, R):
            raise InputError(f"target must be ({condition.shape[0]}, 2, {R}, {R}, {R}), got {tuple(target.shape)}")

    def loss(
        self,
        target: Float[Tensor, "B 2 R R R"],
        condition: Float[Tensor, "B 1 R R R"],
        generator: torch.Generator | None = None,
    ) -> dict[str, Tensor]:
        """Training loss (key "loss") plus its three terms (detached), for one batch of IBS."""
        sums, counts = self.loss_sums(target, condition, generator)
        return combine_ibs_loss(sums, counts.clamp_min(1), self.config.loss_weights)

    def loss_sums(
        self,
        target: Float[Tensor, "B 2 R R R"],
        condition: Float[Tensor, "B 1 R R R"],
        generator: torch.Generator | None = None,
    ) -> tuple[Float[Tensor, " 3"], Float[Tensor, " 3"]]:
        """The loss's unnormalised terms, :func:`ibs_loss_sums` of one pass over this group of IBS.

        Time, noise and the self-conditioning coin (one for the group) come from ``generator`` in that order,
        drawn on the generator's device and moved to the target's (a CPU generator gives the same draws on
        CUDA); None: torch's global generator of the target's device. Dropout draws from the global generator."""
        self._check(condition, target)
        cfg = self.config
        fmt = weights_format(self)  # the trainer's layout (channels-last on the CPU): inputs follow it
        target, condition = target.contiguous(memory_format=fmt), condition.contiguous(memory_format=fmt)
        if cfg.mode == "single_pass":
            return ibs_loss_sums(self.predict_single_pass(condition), target)
        B, dev = target.shape[0], target.device
        g_dev = generator.device if generator is not None else dev
        t = torch.rand(B, device=g_dev, generator=generator).to(dev)
        lam = log_snr(t)
        a, s = (v.view(B, 1, 1, 1, 1).to(target.dtype) for v in alpha_sigma(lam))
        noise = torch.randn(target.shape, device=g_dev, generator=generator, dtype=target.dtype).to(dev)
        noise = noise.contiguous(memory_format=fmt)
        x_t = a * target + s * noise
        self_cond = None
        if torch.rand((), device=g_dev, generator=generator).item() < cfg.self_condition_prob:
            with torch.no_grad():
                self_cond = self(x_t, lam, condition).detach()
        return ibs_loss_sums(self(x_t, lam, condition, self_cond), target)

    @torch.no_grad()
    def sample(
        self,
        condition: Float[Tensor, "B 1 R R R"],
        sampler: str = "fast",
        steps: int | None = None,
        generator: torch.Generator | None = None,
        eta: float | None = None,
        occupancy_budget: int | None = None,
        start_t: float | None = None,
    ) -> Float[Tensor, "B 2 R R R"]:
        """IBS samples in the network encoding (projected: ch0 in {-1, 1}, ch1 in {-1, 1, 2}).

        ``sampler``: "ancestral" (official; ``steps`` default ``sample_steps`` = 50, eta 1), "fast"
        (``fast_steps``, ``fast_eta``) or "template" (a model with a hand prior: from :meth:`template` noised to
        ``template_start_t``, ``template_steps`` steps, eta ``fast_eta``, each sample's occupancy budget the size
        of its template unless ``occupancy_budget`` is given; ``start_t`` overrides ``template_start_t``). The
        single-pass mode ignores all and runs one pass.
        ``occupancy_budget``: surface voxels the projection keeps (:func:`project_x0`; None = official). Runs in
        eval mode (dropout off) and restores the training flag."""
        self._check(condition)
        if occupancy_budget is not None and (
            isinstance(occupancy_budget, bool) or not isinstance(occupancy_budget, int) or occupancy_budget < 1
        ):
            raise ConfigError(
                "IBSDiffusion.sample", "occupancy_budget", occupancy_budget, "must be an int >= 1, or None"
            )
        cfg = self.config
        if start_t is not None and not (isinstance(start_t, int | float) and 0.0 < start_t <= 1.0):
            raise ConfigError("IBSDiffusion.sample", "start_t", start_t, "must be in (0, 1], or None")
        if sampler not in SAMPLERS:
            raise ConfigError("IBSDiffusion.sample", "sampler", sampler, f"use one of {', '.join(SAMPLERS)}")
        was_training = self.training
        if was_training:  # eval() and train() walk every module (~3 ms each): only when the flag must change
            self.eval()
        try:
            if cfg.mode == "single_pass":
                return project_x0(self.predict_single_pass(condition), 0.0, occupancy_budget)
            steps = self.sampler_steps(sampler) if steps is None else steps
            eta = (1.0 if sampler == "ancestral" else cfg.fast_eta) if eta is None else eta
            if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
                raise ConfigError("IBSDiffusion.sample", "steps", steps, "must be an integer >= 1")
            B, dev, dt = condition.shape[0], condition.device, condition.dtype
            shape = (B, 2, *condition.shape[2:])
            fmt = sampling_layout(dev)
            condition = condition.contiguous(memory_format=fmt)
            x = torch.randn(shape, device=dev, dtype=dt, generator=generator).contiguous(memory_format=fmt)
            grid = time_grid(steps)
            if sampler == "template":
                start = self.template(condition)
                if occupancy_budget is None:
                    occupancy_budget = (start[:, 0] > 0).flatten(1).sum(1).clamp_min(1)
                t0 = cfg.template_start_t if start_t is None else float(start_t)
                grid = (np.asarray(grid) * t0).tolist()
                a, s_ = alpha_sigma(log_snr(torch.tensor(t0, dtype=torch.float64)))
                x = (a.item() * start + s_.item() * x).contiguous(memory_format=fmt)
            x0 = x
            with weights_layout(self, fmt):
                # the observation's features are the same at every step (a stand-in denoiser has none)
                kw = {"scene_features": self.unet.scene(condition)} if isinstance(self.unet, IBSUNet) else {}
                for t, s in zip(grid[:-1], grid[1:]):
                    lam = log_snr(torch.full((B,), t, device=dev, dtype=dt))
                    x0 = project_x0(self(x, lam, condition, **kw), t, occupancy_budget)
                    noise = None
                    if s > 0 and eta > 0:
                        noise = torch.randn(shape, device=dev, dtype=dt, generator=generator)
                        noise = noise.contiguous(memory_format=fmt)
                    x = denoise_step(x, x0, t, s, eta, noise)
            return finish_projection(x0, grid[-2], occupancy_budget).contiguous()
        finally:
            if was_training:
                self.train(True)

    @property
    def default_sampler(self) -> str:
        """The sampler ``auto`` means for this model: ``template`` with a hand prior, else ``fast``."""
        return "template" if self.config.hand_prior is not None else "fast"

    def sampler_steps(self, sampler: str) -> int:
        """Steps ``sample`` takes with ``sampler`` when none are given (1 for a single-pass model)."""
        if sampler not in SAMPLERS:
            raise ConfigError("IBSDiffusion.sample", "sampler", sampler, f"use one of {', '.join(SAMPLERS)}")
        if self.config.mode == "single_pass":
            return 1
        cfg = self.config
        return {"fast": cfg.fast_steps, "ancestral": cfg.sample_steps, "template": cfg.template_steps}[sampler]

    def template(self, condition: Float[Tensor, "B 1 R R R"]) -> Float[Tensor, "B 2 R R R"]:
        """The template bisector of each condition (:func:`cadgrasp.ibs.prior.template_bisector`: the model's
        template hand and the observed cloud) in the network encoding; the "template" sampler's start. Needs a
        model with a hand prior (``hand_prior``)."""
        cfg = self.config
        if cfg.hand_prior is None:
            raise ConfigError(
                "IBSDiffusion.sample",
                "sampler",
                "template",
                "needs a model trained with a hand prior (IBSDiffusionConfig.hand_prior); use fast or ancestral",
            )
        fields = hand_template_fields(cfg.hand_prior, cfg.hand_prior_root_m, cfg.hand_prior_q, self.grid)
        out = []
        for c in condition[:, 0].detach().float().cpu().numpy():
            occ, other, th = template_bisector(c, fields, None, self.grid)
            out.append(np.stack([np.where(occ, 1.0, -1.0), np.where(th, 2.0, np.where(other, 1.0, -1.0))]))
        return torch.from_numpy(np.stack(out)).to(device=condition.device, dtype=condition.dtype)

    @staticmethod
    def decode(x0: Float[Tensor, "B 2 R R R"]) -> IBSVoxels:
        """occupancy = ch0 > 0, other-finger = 0.5 < ch1 < 1.5, thumb = ch1 > 1.5 (official ``generate.py``;
        ``ibs.encoding.decode_channels``)."""
        return IBSVoxels(*decode_channels(x0))

    def to_sparse_ibs(self, x0: Float[Tensor, "B 2 R R R"], T_table_ibs: Float[Tensor, "B 4 4"]) -> list[SparseIBS]:
        """One ``SparseIBS`` per sample (IBS frame ``T_table_ibs`` [m]), decoded as :meth:`decode`."""
        if T_table_ibs.shape != (x0.shape[0], 4, 4):
            raise InputError(f"T_table_ibs must be ({x0.shape[0]}, 4, 4), got {tuple(T_table_ibs.shape)}")
        x, T = x0.detach().float().cpu().numpy(), T_table_ibs.detach().double().cpu().numpy()
        return [from_network_output(x[i], T[i], self.grid) for i in range(len(x))]


def occupancy_metrics(pred: IBSVoxels, target: IBSVoxels) -> dict[str, Tensor]:
    """Per-sample voxel IoU of the surface and exact-voxel F1 of the two contact sets, (B,) each."""

    def iou(a: Bool[Tensor, "B R R R"], b: Bool[Tensor, "B R R R"]) -> Tensor:
        inter, union = (a & b).flatten(1).sum(1), (a | b).flatten(1).sum(1)
        return torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(inter, dtype=torch.float32))

    def f1(a: Tensor, b: Tensor) -> Tensor:
        tp, n = (a & b).flatten(1).sum(1), a.flatten(1).sum(1) + b.flatten(1).sum(1)
        return torch.where(n > 0, 2 * tp / n.clamp_min(1), torch.ones_like(tp, dtype=torch.float32))

    return {
        "iou": iou(pred.occupancy, target.occupancy),
        "f1_other": f1(pred.other, target.other),
        "f1_thumb": f1(pred.thumb, target.thumb),
    }
