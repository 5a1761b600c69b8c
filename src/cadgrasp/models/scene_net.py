"""Scene network: per-point features, objectness and graspness of a single-view cloud (DexGraspNet 2.0's backbone
and first heads, official section 3; seeds in :mod:`cadgrasp.models.scene_seeds`).

Input: the view's sampled points (N, 3) [m] in the camera' frame (the camera frame turned by the dataset's
``R_aug`` about the optical axis), each with the flat index v W + u of the pixel it was back-projected from,
and the image size (H, W) (``ViewCloudDataset`` keys ``points``, ``pixel_index``, ``image_hw``).
Output per point: a feature (C), 2 objectness logits (table, object) and graspness in log(g + 1e-3) space.

**Departure from the official backbone (MinkUNet14D on 5 mm voxels).** No sparse-convolution package works on
CPU-only torch here (spconv's CPU build is a debug build whose backward fails, MinkowskiEngine does
not build, torchsparse is not on PyPI), and dense 3D convolutions over the workspace are far too slow. The cloud
is a single depth view, so its pixel grid already *is* its neighbourhood structure: points are scattered into a
range image, ``pixel_stride`` x coarser than the view (mean camera' xyz per cell + a validity channel; empty
cells are 0), a plain 2D U-Net (stride-2 convs down, transposed convs up, skip concatenation, one residual
BasicBlock per stage, first kernel 5, as MinkUNet14D's layout) gives a feature per cell, and each point takes
its cell's feature (``gather="nearest"``, the analogue of MinkowskiEngine's ``quantize2original``) or a bilinear
blend of the four nearest cells. At 640 x 480 and the default camera (fx = 607 px, 0.55-0.85 m away) a
4-pixel cell is 3.6-5.6 mm, about the official 5 mm voxel.

What it gives up:

* **Rotation augmentation is only half seen.** The dataset turns the xyz values about the optical axis, but the
  grid of pixels stays as rendered, so the network sees rotated coordinates on an unrotated grid (a 3D sparse
  network sees the rotated geometry itself). It must learn the in-plane rotation from the xyz channels.
* **Organised clouds only.** The input must come with pixel indices of one image; an unorganised cloud (merged
  views, a mesh sampling) must first be projected with the camera intrinsics into such an image.
* **Occlusion edges are neighbours.** Cells adjacent in the image but far apart in depth share a 3 x 3
  neighbourhood (a voxel grid separates them); the xyz channels let the network tell them apart.
* Points falling in one cell share one feature (as points in one official voxel do). The heads, though, are
  by default linear in each point's offset from its cell's mean point with slopes predicted per cell
  (``offset_heads``): a 4-pixel cell on an object's rim also holds table points, and one label per cell caps
  the objectness accuracy at 99.6 % on 640 x 480 views (measured: 0.4 % of points are outvoted in their cell;
  0.07 % with 2-pixel cells), below the 99.75 % of the RANSAC-plane baseline on noise-free views.

Speed (``scripts/bench_scene_net.py``, one thread): the default config (width 16, 1.54 M parameters) takes
0.12-0.16 s of CPU time per 20,000-point 640 x 480 view (0.24-0.31 s wall on the shared machine at
load 8). Use one torch thread on a loaded machine: two threads spin-wait and ran 3-10x slower there.

Losses (:meth:`SceneNet.loss`, the official ``forward``): objectness cross-entropy, mean over the points of a
view; SmoothL1 (beta 1) on graspness over the ground-truth object points, summed and divided by their number
(+ 1e-6), times the view's ``has_graspness``; each weighted 1, averaged over the views of the batch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.models.pretrained import PretrainedModel

NORMS = ("batch", "group", "none")
GATHERS = ("nearest", "bilinear")
IN_CHANNELS = 4  # mean xyz of the cell (3) + validity (1)


def _int(owner: str, name: str, value, low: int, high: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low or (high is not None and value > high):
        rng = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ConfigError(owner, name, value, f"must be an integer {rng}")


@dataclass(frozen=True)
class SceneNetConfig:
    width: int = 16
    """Channels of the first U-Net stage; stage i has ``width * min(2**i, max_multiplier)`` (official stem: 32)."""
    depth: int = 4
    """Stride-2 downsamplings (MinkUNet14D: 4); the padded grid is a multiple of ``2**depth`` cells."""
    max_multiplier: int = 8
    """Cap on the channel multiplier of the deep stages (MinkUNet14D's 32 -> 256 is 8)."""
    blocks: int = 1
    """Residual BasicBlocks per stage (MinkUNet14D: 1)."""
    norm: str = "batch"
    """``batch`` (BatchNorm2d, as MinkUNet14D), ``group`` (GroupNorm) or ``none``."""
    groups: int = 8
    """GroupNorm groups (``norm="group"``); ``width`` must be a multiple of it."""
    first_kernel: int = 5
    """Kernel of the stem convolution (odd; MinkUNet14D: 5)."""
    feature_dim: int = 128
    """Per-point feature size C, the final 1 x 1 convolution's output (official: 512)."""
    pixel_stride: int = 4
    """Image pixels per grid cell along each axis (4 at 640 x 480 is ~5 mm, the official voxel)."""
    gather: str = "nearest"
    """How a point takes its feature: its cell's (``nearest``) or bilinear between the 4 nearest cells."""
    coord_scale_m: float = 0.1
    """Input xyz = (point - mean point of the view) / this [m], so the channels are of order 1."""
    offset_heads: bool = True
    """Heads linear in the point's offset from its cell's mean point, with cell-wise coefficients: points
    sharing a cell get their own objectness / graspness (a cell on an object's rim holds table points too)."""
    offset_scale_m: float = 0.005
    """The offset is divided by this [m] (about a cell) before the heads see it."""
    height_head: bool = False
    """Departure (off by default): a small MLP corrects the objectness logits from each point's height above the
    table plane [m] (given, or fitted as ``cadgrasp.camera`` fits it): in object-disjoint test scenes the
    CPU-trained network calls 1.5 % of the points table that stand more than 1 cm above it (docs/stage1.md).
    ``forward`` then needs ``height``; features and graspness are unchanged."""
    height_scales_m: tuple[float, ...] = (0.0025, 0.005, 0.01, 0.02)
    """The height head sees tanh(height / s) for each s [m] (bounded features at the scales of a table's noise)."""
    height_hidden: int = 16
    """Hidden units of the height head's two layers."""
    freeze_backbone: bool = False
    """Train only the height head (the backbone, its BatchNorm statistics and the other heads stay as loaded):
    the features a wrist model was trained on do not move."""
    objectness_weight: float = 1.0
    """Weight of the objectness cross-entropy (official: 1)."""
    graspness_weight: float = 1.0
    """Weight of the graspness SmoothL1 (official: 1)."""

    def __post_init__(self) -> None:
        owner = "SceneNetConfig"
        _int(owner, "width", self.width, 1)
        _int(owner, "depth", self.depth, 0, 7)
        _int(owner, "max_multiplier", self.max_multiplier, 1)
        _int(owner, "blocks", self.blocks, 0)
        _int(owner, "groups", self.groups, 1)
        _int(owner, "feature_dim", self.feature_dim, 1)
        _int(owner, "pixel_stride", self.pixel_stride, 1)
        _int(owner, "first_kernel", self.first_kernel, 1)
        if self.norm not in NORMS:
            raise ConfigError(owner, "norm", self.norm, f"use one of {', '.join(NORMS)}")
        if self.norm == "group" and self.width % self.groups:
            raise ConfigError(owner, "groups", self.groups, f"must divide width = {self.width} (GroupNorm)")
        if self.first_kernel % 2 == 0:
            raise ConfigError(owner, "first_kernel", self.first_kernel, "must be odd (same-size padding)")
        if self.gather not in GATHERS:
            raise ConfigError(owner, "gather", self.gather, f"use one of {', '.join(GATHERS)}")
        for name in ("coord_scale_m", "offset_scale_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(owner, name, getattr(self, name), "must be > 0 [m]")
        for name in ("objectness_weight", "graspness_weight"):
            if not getattr(self, name) >= 0:
                raise ConfigError(owner, name, getattr(self, name), "must be >= 0")
        scales = tuple(float(x) for x in self.height_scales_m)
        if not scales or not all(x > 0 and x < float("inf") for x in scales):
            raise ConfigError(owner, "height_scales_m", self.height_scales_m, "must be one or more lengths > 0 [m]")
        object.__setattr__(self, "height_scales_m", scales)
        _int(owner, "height_hidden", self.height_hidden, 1)
        if self.freeze_backbone and not self.height_head:
            raise ConfigError(owner, "freeze_backbone", True, "trains only the height head: set height_head too")

    def channels(self) -> list[int]:
        """Channels of stages 0..depth."""
        return [self.width * min(2**i, self.max_multiplier) for i in range(self.depth + 1)]


@dataclass
class SceneNetOutput:
    """Per-point outputs; tensors are (B, N, ...) from :meth:`SceneNet.forward`, (N, ...) after :meth:`for_view`."""

    features: torch.Tensor | None
    """(B, N, C) per-point features (what the wrist model is conditioned on); None from ``with_features=False``."""
    objectness_logits: torch.Tensor
    """(B, N, 2) logits of (table, object)."""
    graspness: torch.Tensor
    """(B, N) graspness in log(g + 1e-3) space."""

    def for_view(self, b: int) -> SceneNetOutput:
        """The outputs of view ``b`` of the batch: (N, C), (N, 2), (N,)."""
        f = None if self.features is None else self.features[b]
        return SceneNetOutput(f, self.objectness_logits[b], self.graspness[b])


def _norm(kind: str, channels: int, groups: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(groups, channels)
    return nn.Identity()


def _conv_norm_relu(conv: nn.Module, out: int, cfg: SceneNetConfig) -> nn.Sequential:
    return nn.Sequential(conv, _norm(cfg.norm, out, cfg.groups), nn.ReLU(inplace=True))


class BasicBlock(nn.Module):
    """Two 3 x 3 convolutions with a residual connection (ResNet / MinkUNet BasicBlock)."""

    def __init__(self, c_in: int, c_out: int, cfg: SceneNetConfig) -> None:
        super().__init__()
        bias = cfg.norm == "none"
        self.conv1 = nn.Conv2d(c_in, c_out, 3, padding=1, bias=bias)
        self.norm1 = _norm(cfg.norm, c_out, cfg.groups)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, padding=1, bias=bias)
        self.norm2 = _norm(cfg.norm, c_out, cfg.groups)
        self.skip = (
            nn.Identity()
            if c_in == c_out
            else nn.Sequential(nn.Conv2d(c_in, c_out, 1, bias=bias), _norm(cfg.norm, c_out, cfg.groups))
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(x)), inplace=True)
        return F.relu(self.norm2(self.conv2(y)) + self.skip(x), inplace=True)


def _stage(c_in: int, c_out: int, cfg: SceneNetConfig) -> nn.Sequential:
    if cfg.blocks == 0:
        return nn.Sequential(_conv_norm_relu(nn.Conv2d(c_in, c_out, 3, padding=1), c_out, cfg))
    return nn.Sequential(*(BasicBlock(c_in if i == 0 else c_out, c_out, cfg) for i in range(cfg.blocks)))


class RangeUNet(nn.Module):
    """2D U-Net over the range image: (B, 4, Hp, Wp) -> (B, feature_dim, Hp, Wp); Hp, Wp multiples of 2**depth."""

    def __init__(self, cfg: SceneNetConfig) -> None:
        super().__init__()
        ch = cfg.channels()
        bias = cfg.norm == "none"
        k = cfg.first_kernel
        self.stem = _conv_norm_relu(nn.Conv2d(IN_CHANNELS, ch[0], k, padding=k // 2, bias=bias), ch[0], cfg)
        self.enc0 = _stage(ch[0], ch[0], cfg)
        self.down = nn.ModuleList(
            _conv_norm_relu(nn.Conv2d(ch[i], ch[i + 1], 2, stride=2, bias=bias), ch[i + 1], cfg)
            for i in range(cfg.depth)
        )
        self.enc = nn.ModuleList(_stage(ch[i + 1], ch[i + 1], cfg) for i in range(cfg.depth))
        self.up = nn.ModuleList(
            _conv_norm_relu(nn.ConvTranspose2d(ch[i + 1], ch[i], 2, stride=2, bias=bias), ch[i], cfg)
            for i in range(cfg.depth)
        )
        self.dec = nn.ModuleList(_stage(2 * ch[i], ch[i], cfg) for i in range(cfg.depth))
        self.final = nn.Conv2d(ch[0], cfg.feature_dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.final(self.trunk(x))

    def trunk(self, x: torch.Tensor) -> torch.Tensor:
        """Everything but the final 1 x 1 convolution: (B, 4, Hp, Wp) -> (B, width, Hp, Wp)."""
        skips = [self.enc0(self.stem(x))]
        for down, enc in zip(self.down, self.enc, strict=True):
            skips.append(enc(down(skips[-1])))
        y = skips.pop()
        for i in reversed(range(len(self.up))):
            y = self.dec[i](torch.cat([self.up[i](y), skips.pop()], dim=1))
        return y


def grid_size(image_hw: tuple[int, int], pixel_stride: int, multiple: int) -> tuple[int, int]:
    """(Hp, Wp): cells covering the image at ``pixel_stride``, padded up to a multiple of ``multiple``."""

    def up(n: int, m: int) -> int:
        return -(-n // m) * m

    return up(-(-image_hw[0] // pixel_stride), multiple), up(-(-image_hw[1] // pixel_stride), multiple)


class SceneNet(PretrainedModel):
    """Range-image U-Net + linear heads (objectness 2 logits, graspness 1) over a single-view cloud."""

    kind: ClassVar[str] = "scene_net"
    config_class: ClassVar[type] = SceneNetConfig

    def __init__(self, config: SceneNetConfig | None = None) -> None:
        config = config or SceneNetConfig()
        if not isinstance(config, SceneNetConfig):
            raise InputError(f"SceneNet needs a SceneNetConfig, got {type(config).__name__}")
        super().__init__(config)
        self.config = config
        self.backbone = RangeUNet(config)
        # official: Linear(512 -> 3) = 2 objectness + 1 graspness; with offset heads also their 3 x 3 slopes
        self.heads = nn.Linear(config.feature_dim, 12 if config.offset_heads else 3)
        self.height_mlp = None
        if config.height_head:
            n_in, h = len(config.height_scales_m) + 2, config.height_hidden
            self.height_mlp = nn.Sequential(nn.Linear(n_in, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, 2))
            # zero last layer: the head starts as the identity, so a fine-tune starts from the loaded network
            nn.init.zeros_(self.height_mlp[-1].weight)
            nn.init.zeros_(self.height_mlp[-1].bias)
        if config.freeze_backbone:
            for p in [*self.backbone.parameters(), *self.heads.parameters()]:
                p.requires_grad_(False)

    def adapt_init_state(self, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Another scene network's weights fitted to this one (``train --init``): a network without the height head
        gains this one's fresh head (zero last layer), so a fine-tune starts from exactly its outputs; a network
        with one gives this one, if it has none, everything but the head (the shipped network into a ``cpu`` run)."""
        out = dict(state)
        if self.height_mlp is None:
            out = {k: v for k, v in out.items() if not k.startswith("height_mlp.")}
        for name, value in self.state_dict().items():
            if name.startswith("height_mlp.") and name not in out:
                out[name] = value
        return out

    def train(self, mode: bool = True) -> SceneNet:
        """As ``nn.Module.train``; a frozen backbone stays in eval mode (its BatchNorm statistics do not move)."""
        super().train(mode)
        if self.config.freeze_backbone:
            self.backbone.eval()
        return self

    @property
    def feature_dim(self) -> int:
        return self.config.feature_dim

    def range_image(
        self, points: torch.Tensor, pixel_index: torch.Tensor, image_hw: tuple[int, int] | torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Scatter the cloud into the grid: image (B, 4, Hp, Wp), each point's flat cell index (B, N) and its
        offset from its cell's mean point (B, N, 3) in units of ``offset_scale_m``."""
        cfg = self.config
        H, W = _check_inputs(points, pixel_index, image_hw)
        B, N, _ = points.shape
        Hp, Wp = grid_size((H, W), cfg.pixel_stride, 2**cfg.depth)
        v, u = pixel_index // W, pixel_index % W
        cell = (v // cfg.pixel_stride) * Wp + u // cfg.pixel_stride  # (B, N)
        flat = (cell + torch.arange(B, device=cell.device)[:, None] * (Hp * Wp)).reshape(-1)
        # centring on the view's mean point makes the input independent of where the workspace sits in the frame
        x = ((points - points.mean(dim=1, keepdim=True)) / cfg.coord_scale_m).reshape(-1, 3)
        sums = points.new_zeros(B * Hp * Wp, 3).index_add_(0, flat, x)
        count = points.new_zeros(B * Hp * Wp).index_add_(0, flat, points.new_ones(B * N))
        mean = sums / count.clamp(min=1)[:, None]
        image = torch.cat([mean, (count > 0).to(points.dtype)[:, None]], dim=1)
        offset = ((x - mean[flat]) * (cfg.coord_scale_m / cfg.offset_scale_m)).reshape(B, N, 3)
        return image.reshape(B, Hp, Wp, IN_CHANNELS).permute(0, 3, 1, 2).contiguous(), cell, offset

    def forward(
        self,
        points: torch.Tensor,
        pixel_index: torch.Tensor,
        image_hw: tuple[int, int] | torch.Tensor,
        with_features: bool = True,
        height: torch.Tensor | None = None,
    ) -> SceneNetOutput:
        """points (B, N, 3) [m] camera', pixel_index (B, N) int64 (v W + u), image_hw (H, W) [px] -> outputs.

        ``height`` (B, N) [m]: each point's height above the table plane, which a network with ``height_head``
        needs (and any other ignores).

        ``with_features=False`` leaves ``features`` None and applies the heads through the final 1 x 1
        convolution composed with them (the same linear map, up to rounding): training needs only the heads,
        and the C-channel grid would be most of a training step's cost (~0.2 s of ~0.8 s at C = 128)."""
        image, cell, offset = self.range_image(points, pixel_index, image_hw)
        # channels-last runs the CPU convolutions about 2x faster than the contiguous layout (measured)
        trunk = self.backbone.trunk(image.contiguous(memory_format=torch.channels_last))  # (B, width, Hp, Wp)
        final = self.backbone.final
        if with_features:
            feats = self._gather(final(trunk), cell, pixel_index, image_hw)  # (B, N, C)
            heads = self.heads(feats)
        else:
            feats = None
            w = self.heads.weight @ final.weight[:, :, 0, 0]  # (3 or 12, width)
            b = self.heads.weight @ final.bias + self.heads.bias
            heads = self._gather(F.conv2d(trunk, w[:, :, None, None], b), cell, pixel_index, image_hw)
        if self.config.offset_heads:  # value + slope . offset, per head
            B, N, _ = heads.shape
            slope = heads[..., 3:].reshape(B, N, 3, 3)
            heads = heads[..., :3] + (slope * offset[:, :, None, :].to(slope.dtype)).sum(-1)
        logits = heads[..., :2]
        if self.height_mlp is not None:
            logits = logits + self.height_mlp(self.height_features(height, logits))
        return SceneNetOutput(feats, logits, heads[..., 2])

    def height_features(self, height: torch.Tensor | None, logits: torch.Tensor) -> torch.Tensor:
        """(B, N, S + 2): tanh(height / s) per scale s, and the backbone's two objectness logits."""
        if height is None:
            raise InputError(
                "this scene network's objectness uses each point's height above the table (height_head): pass "
                "height (B, N) [m], the points' table-frame z"
            )
        if height.shape != logits.shape[:2]:
            raise InputError(f"height must be (B, N) = {tuple(logits.shape[:2])}, got {tuple(height.shape)}")
        s = torch.tensor(self.config.height_scales_m, dtype=logits.dtype, device=logits.device)
        return torch.cat([torch.tanh(height.to(logits.dtype)[..., None] / s), logits], -1)

    def _gather(self, grid: torch.Tensor, cell: torch.Tensor, pixel_index: torch.Tensor, image_hw) -> torch.Tensor:
        """Per-point values (B, N, C) of the cell grid (B, C, Hp, Wp): each point's cell, or bilinear."""
        B, C, Hp, Wp = grid.shape
        if self.config.gather == "nearest":
            cells = grid.permute(0, 2, 3, 1).reshape(B, Hp * Wp, C)  # a view in the channels-last layout
            return cells.gather(1, cell[:, :, None].expand(B, cell.shape[1], C))
        H, W = _hw(image_hw)
        s = self.config.pixel_stride
        v, u = (pixel_index // W).to(grid.dtype), (pixel_index % W).to(grid.dtype)
        # pixel centre in cell units, normalised for grid_sample(align_corners=False)
        gx, gy = (u + 0.5) / s / Wp * 2 - 1, (v + 0.5) / s / Hp * 2 - 1
        sampled = F.grid_sample(grid, torch.stack([gx, gy], -1)[:, None], mode="bilinear", align_corners=False)
        return sampled[:, :, 0].transpose(1, 2)

    def loss(
        self,
        out: SceneNetOutput,
        objectness: torch.Tensor,
        graspness: torch.Tensor,
        has_graspness: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """DexGraspNet 2.0's losses. objectness (B, N) int64 {0, 1}, graspness (B, N) log(g + 1e-3) targets,
        has_graspness (B,) 1 where the view's graspness label holds grasps (None: all). Returns ``loss`` (scalar,
        optimised) and per-batch means ``loss_objectness``, ``loss_graspness``, ``acc_objectness``,
        ``abs_graspness`` (mean |error| of log graspness on object points)."""
        B, N = objectness.shape
        obj = objectness.to(out.graspness.dtype)
        ce = F.cross_entropy(out.objectness_logits.reshape(-1, 2).float(), objectness.reshape(-1), reduction="none")
        loss_obj = ce.reshape(B, N).mean(dim=1)
        n_obj = obj.sum(dim=1) + 1e-6
        err = (out.graspness.float() - graspness) * obj
        loss_g = F.smooth_l1_loss(err, torch.zeros_like(err), reduction="none").sum(dim=1) / n_obj
        if has_graspness is not None:
            loss_g = loss_g * has_graspness.reshape(B).to(loss_g.dtype)
        cfg = self.config
        loss = cfg.objectness_weight * loss_obj + cfg.graspness_weight * loss_g
        acc = (out.objectness_logits.argmax(dim=-1) == objectness).float().mean(dim=1)
        return {
            "loss": loss.mean(),
            "loss_objectness": loss_obj.mean().detach(),
            "loss_graspness": loss_g.mean().detach(),
            "acc_objectness": acc.mean(),
            "abs_graspness": (err.abs().sum(dim=1) / n_obj).mean().detach(),
        }


def _hw(image_hw) -> tuple[int, int]:
    if isinstance(image_hw, torch.Tensor):
        hw = image_hw.reshape(-1, 2) if image_hw.ndim > 1 else image_hw.reshape(1, 2)
        if not bool((hw == hw[0]).all()):
            raise InputError(
                f"image_hw differs between the views of the batch ({hw.tolist()}); batch views of one image size"
            )
        image_hw = tuple(int(n) for n in hw[0])
    if len(image_hw) != 2 or min(int(n) for n in image_hw) < 1:
        raise InputError(f"image_hw must be (H, W) in pixels, got {image_hw}")
    return int(image_hw[0]), int(image_hw[1])


def _check_inputs(points: torch.Tensor, pixel_index: torch.Tensor, image_hw) -> tuple[int, int]:
    H, W = _hw(image_hw)
    if points.ndim != 3 or points.shape[-1] != 3:
        raise InputError(f"points must be (B, N, 3) [m], got shape {tuple(points.shape)}; add a batch axis")
    if pixel_index.shape != points.shape[:2]:
        raise InputError(
            f"pixel_index must be (B, N) = {tuple(points.shape[:2])} like points, got {tuple(pixel_index.shape)}"
        )
    if pixel_index.dtype != torch.int64:
        raise InputError(f"pixel_index must be int64 (flat v W + u), got {pixel_index.dtype}")
    if pixel_index.numel() and (int(pixel_index.min()) < 0 or int(pixel_index.max()) >= H * W):
        raise InputError(
            f"pixel_index must lie in [0, H W) = [0, {H * W}) for image_hw = ({H}, {W}), got "
            f"[{int(pixel_index.min())}, {int(pixel_index.max())}]; pass the view's own image size"
        )
    return H, W
