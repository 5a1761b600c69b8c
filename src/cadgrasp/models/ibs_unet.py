"""The IBS denoiser: the LAS-Diffusion-style 3D UNet of the official IBS model (reference section 4).

Four levels R, R/2, R/4, R/8 (40, 20, 10, 5 by default) with ``base_channels`` x (1, 2, 4, 8) channels. A scene
encoder turns the (1, R, R, R) observation grid into one feature map per level (s0..s3) and both the down and
the up path concatenate the scene feature of their resolution, as the official network:

  down  level i: [x, s_i] -> ResnetBlock -> h_i -> stride-2 conv (not after the last level)
  mid   two ResnetBlocks at 8 C on R/8
  up    level i = 3, 2, 1: [x, h_i, s_i] -> ResnetBlock -> nearest x2 + conv3   (h_0 is never used)
  head  norm -> SiLU -> conv3 -> 2 channels

The network is conditioned on the log-SNR lambda (not on t) through a learned sinusoidal embedding; every
ResnetBlock adds a projection of it after its first conv. ResnetBlocks end with a zero-initialised conv and
always carry a 1x1x1 residual conv, so a fresh block is that linear map. Self-attention is off, as in the
official code (its attention resolutions never match a level).

Departure: ``norm`` is configurable ("group" official, min(C, 32) groups; "batch"; "none"), for CPU speed
measurements (``scripts/bench_ibs_unet.py``). On the 2-core machine GroupNorm in fp32 was the fastest of the
three and "none" trains unstably (its fresh outputs are large; it diverged at lr 5e-3 on a toy set where
GroupNorm fell 30x), so the default stays "group".

Departure (off by default): with a template hand grid the scene encoder first adds the hand prior's distance
channels to the observation (:mod:`cadgrasp.ibs.prior`), so its stem takes 4 channels instead of 1.
"""

import math

import torch
import torch.nn.functional as F
from jaxtyping import Float
from torch import Tensor, nn

from cadgrasp.errors import ConfigError
from cadgrasp.ibs.prior import PRIOR_CHANNELS, hand_distance, prior_channels
from cadgrasp.structures import IBS_RESOLUTION

NORMS = ("group", "batch", "none")
LEVELS = 4
"""Resolution levels R, R/2, R/4, R/8: R must be a multiple of 8."""


def make_norm(kind: str, channels: int) -> nn.Module:
    if kind == "group":
        return nn.GroupNorm(math.gcd(32, channels), channels)  # min(C, 32) groups for the power-of-two widths
    if kind == "batch":
        return nn.BatchNorm3d(channels)
    if kind == "none":
        return nn.Identity()
    raise ConfigError("IBSUNet", "norm", kind, f"use one of {', '.join(NORMS)}")


class Conv3d(nn.Conv3d):
    """nn.Conv3d that keeps small fp32 CPU inputs on oneDNN.

    PyTorch sends a float32 CPU conv with N * C * D * H <= 20480 (e.g. batch 1, 8 channels at 40^3) to its
    native ``slow_conv3d``, measured 4-6x slower here than oneDNN on the same input (112 vs 18 ms for
    8 -> 8 channels at 40^3, 2 threads); one-IBS sampling is exactly that case. Channels-last inputs (the
    samplers' CPU layout) always go to oneDNN: PyTorch sends their 1x1x1 convs to ``slow_conv3d`` too (24 -> 8
    channels at 40^3: 11.8 ms, a tenth of a sampling step). Same parameters and outputs."""

    def forward(self, x: Tensor) -> Tensor:
        if (
            x.device.type == "cpu"
            and x.dtype == torch.float32
            and self.padding_mode == "zeros"
            and not torch.is_autocast_enabled("cpu")
            and torch.backends.mkldnn.is_available()
            and (
                x.shape[0] * x.shape[1] * x.shape[2] * x.shape[3] <= 20480
                or x.is_contiguous(memory_format=torch.channels_last_3d)
            )
        ):
            return torch.mkldnn_convolution(
                x, self.weight, self.bias, self.padding, self.stride, self.dilation, self.groups
            )
        return super().forward(x)


def conv3(c_in: int, c_out: int, stride: int = 1) -> nn.Conv3d:
    return Conv3d(c_in, c_out, 3, stride=stride, padding=1)


class LearnedSinusoidalPosEmb(nn.Module):
    """lambda (B,) -> (B, dim + 1): [lambda, sin(2 pi w lambda), cos(2 pi w lambda)] with learned w (dim / 2)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim % 2:
            raise ConfigError("LearnedSinusoidalPosEmb", "dim", dim, "must be even")
        self.weights = nn.Parameter(torch.randn(dim // 2))

    def forward(self, x: Float[Tensor, " B"]) -> Float[Tensor, "B D"]:
        f = x[:, None] * self.weights[None] * (2 * math.pi)
        return torch.cat([x[:, None], f.sin(), f.cos()], dim=-1)


class ResnetBlock(nn.Module):
    """norm -> SiLU -> conv3 (+ time) -> norm -> SiLU -> dropout -> zero-init conv3, plus a 1x1x1 residual conv."""

    def __init__(self, c_in: int, c_out: int, time_dim: int | None, norm: str, dropout: float) -> None:
        super().__init__()
        self.norm1, self.conv1 = make_norm(norm, c_in), conv3(c_in, c_out)
        self.time = nn.Sequential(nn.SiLU(), nn.Linear(time_dim, c_out)) if time_dim else None
        self.norm2, self.drop, self.conv2 = make_norm(norm, c_out), nn.Dropout(dropout), conv3(c_out, c_out)
        nn.init.zeros_(self.conv2.weight)
        nn.init.zeros_(self.conv2.bias)
        self.res = Conv3d(c_in, c_out, 1)

    def forward(self, x: Tensor, t: Tensor | None = None) -> Tensor:
        h = self.conv1(F.silu(self.norm1(x)))
        if self.time is not None:
            h = h + self.time(t)[:, :, None, None, None]
        h = self.conv2(self.drop(F.silu(self.norm2(h))))
        return h + self.res(x)


class Upsample(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = conv3(channels, channels)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(F.interpolate(x, scale_factor=2.0, mode="nearest"))


class SceneEncoder(nn.Module):
    """Observation grid (B, 1, R, R, R) -> s0 (C, R), s1 (C, R/2), s2 (2C, R/4), s3 (4C, R/8).

    With ``hand_grid`` (R, R, R), a template hand's voxels in the IBS frame (departure, :mod:`cadgrasp.ibs.prior`),
    the observation first gains the prior's distance channels (:func:`cadgrasp.ibs.prior.prior_channels`)."""

    def __init__(
        self, base: int, norm: str, dropout: float, hand_grid: Tensor | None = None, prior_cap: int = 8
    ) -> None:
        super().__init__()
        self.channels = [base, base, 2 * base, 4 * base]
        self.prior_cap = prior_cap
        if hand_grid is not None:
            self.register_buffer("hand_grid", hand_grid.float())
            # derived from hand_grid, so not saved; recomputed when loading replaces hand_grid
            self.register_buffer("hand_distance", hand_distance(self.hand_grid, prior_cap), persistent=False)
            self.register_load_state_dict_post_hook(lambda module, _keys: module.refresh_hand_distance())
        else:
            self.hand_grid = self.hand_distance = None
        self.stem = conv3(1 + (PRIOR_CHANNELS if hand_grid is not None else 0), base)
        self.stages = nn.ModuleList(
            nn.Sequential(
                ResnetBlock(self.channels[i], self.channels[i + 1], None, norm, dropout),
                conv3(self.channels[i + 1], self.channels[i + 1], stride=2),
            )
            for i in range(LEVELS - 1)
        )

    def refresh_hand_distance(self) -> None:
        if self.hand_grid is not None:
            self.hand_distance = hand_distance(self.hand_grid, self.prior_cap)

    def forward(self, cond: Tensor) -> list[Tensor]:
        if self.hand_grid is not None:
            channels_last = cond.dim() == 5 and cond.is_contiguous(memory_format=torch.channels_last_3d)
            cond = prior_channels(cond, self.hand_distance, self.prior_cap)
            if channels_last:
                cond = cond.contiguous(memory_format=torch.channels_last_3d)
        feats = [self.stem(cond)]
        for stage in self.stages:
            feats.append(stage(feats[-1]))
        return feats


class IBSUNet(nn.Module):
    """x0-predicting denoiser: (x_t, self-condition, lambda, observation grid) -> x0_hat (B, 2, R, R, R)."""

    def __init__(
        self,
        resolution: int = IBS_RESOLUTION,
        base_channels: int = 32,
        norm: str = "group",
        dropout: float = 0.1,
        sinusoidal_dim: int = 32,
        channels: int = 2,
        full_res_skip: bool = False,
        hand_grid: Tensor | None = None,
        prior_cap: int = 8,
    ) -> None:
        super().__init__()
        if resolution < 8 or resolution % 8:
            raise ConfigError("IBSUNet", "resolution", resolution, "must be a multiple of 8 (4 levels R .. R/8)")
        if base_channels < 1:
            raise ConfigError("IBSUNet", "base_channels", base_channels, "must be >= 1 (paper 32)")
        make_norm(norm, 1)  # validates the name
        C = base_channels
        dims = [C * m for m in (1, 2, 4, 8)]
        t_dim = 4 * C
        self.resolution, self.channels = resolution, channels
        self.time_mlp = nn.Sequential(
            LearnedSinusoidalPosEmb(sinusoidal_dim),
            nn.Linear(sinusoidal_dim + 1, t_dim),
            nn.SiLU(),
            nn.Linear(t_dim, t_dim),
        )
        self.scene = SceneEncoder(C, norm, dropout, hand_grid, prior_cap)
        sc = self.scene.channels
        self.inp = conv3(2 * channels, C)  # x_t and the self-condition
        x_in = [C, *dims[:-1]]
        self.down = nn.ModuleList(ResnetBlock(x_in[i] + sc[i], dims[i], t_dim, norm, dropout) for i in range(LEVELS))
        self.downsample = nn.ModuleList(conv3(dims[i], dims[i], stride=2) for i in range(LEVELS - 1))
        self.mid = nn.ModuleList(ResnetBlock(dims[-1], dims[-1], t_dim, norm, dropout) for _ in range(2))
        self.up = nn.ModuleList()
        self.upsample = nn.ModuleList()
        c = dims[-1]
        for i in reversed(range(1, LEVELS)):
            self.up.append(ResnetBlock(c + dims[i] + sc[i], dims[i - 1], t_dim, norm, dropout))
            self.upsample.append(Upsample(dims[i - 1]))
            c = dims[i - 1]
        # departure (off by default): the official up path never uses h0, so the 40^3 detail of x_t and of the
        # scene reaches the head only through the 20^3 level; this block adds that skip at full resolution
        self.up0 = ResnetBlock(C + C + sc[0], C, t_dim, norm, dropout) if full_res_skip else None
        self.head = nn.Sequential(make_norm(norm, C), nn.SiLU(), conv3(C, channels))

    def forward(
        self,
        x_t: Float[Tensor, "B X R R R"],
        log_snr: Float[Tensor, " B"],
        condition: Float[Tensor, "B 1 R R R"],
        self_cond: Float[Tensor, "B X R R R"] | None = None,
        scene_features: list[Tensor] | None = None,
    ) -> Float[Tensor, "B X R R R"]:
        """``scene_features``: ``self.scene(condition)``, computed once by a sampler (the observation does not
        change between its steps; a quarter of a pass at width 8), else here."""
        if x_t.shape[-1] != self.resolution or condition.shape[-3:] != x_t.shape[-3:]:
            raise ConfigError(
                "IBSUNet", "input", tuple(x_t.shape), f"grids must be {self.resolution}^3 (the model's resolution)"
            )
        if self_cond is None:
            self_cond = torch.zeros_like(x_t)
        t = self.time_mlp(log_snr.to(x_t.dtype))
        s = self.scene(condition) if scene_features is None else scene_features
        x = self.inp(torch.cat([x_t, self_cond], 1))
        h = []
        for i, block in enumerate(self.down):
            x = block(torch.cat([x, s[i]], 1), t)
            h.append(x)
            if i < LEVELS - 1:
                x = self.downsample[i](x)
        for block in self.mid:
            x = block(x, t)
        for j, (block, up) in enumerate(zip(self.up, self.upsample)):
            i = LEVELS - 1 - j
            x = up(block(torch.cat([x, h[i], s[i]], 1), t))
        if self.up0 is not None:
            x = self.up0(torch.cat([x, h[0], s[0]], 1), t)
        return self.head(x)
