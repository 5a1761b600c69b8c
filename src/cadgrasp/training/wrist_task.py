"""Training task ``wrist``: the wrist-pose diffusion and joint head (:class:`cadgrasp.models.wrist_diffusion.
WristDiffusion`) on :class:`cadgrasp.data.datasets.GraspPoseDataset` views, over a **frozen** scene network.

    cadgrasp train wrist DATA --preset ci|cpu|gpu --out RUN

A step: the batch's clouds go through the frozen scene network under ``torch.no_grad`` (eval mode), the
per-point features are gathered at each grasp's ``seed_index``, and the wrist loss (10 x v-MSE + 1 x joint
SmoothL1, reference section 3) is taken over the valid grasps only (a view without an assigned grasp adds
nothing). Each view draws its diffusion steps and noise from its own generator, seeded with the trainer's
``batch["sample_seeds"]``, so a view trains alike in a one-process and a ``torchrun`` run. The scene network
is loaded with ``SceneNet.from_pretrained(scene_weights)``: a model folder (a ``cadgrasp train scene`` run)
or ``"scene_net"`` for the shipped default weights; override it with ``data.scene_weights=RUN``. Its
``feature_dim`` must equal the wrist model's (the task checks).

Presets (model config, dataset config, training settings):

* ``ci``: a tiny denoiser on 2,000-point clouds, 16 grasps per view, over a randomly initialised (seeded) tiny
  scene network: seconds on CPU, no trained weights needed.
* ``cpu`` (the shipped default weights): the official MLP (512, 256) on the ``cpu`` scene network's 128-d
  features, 20,000-point clouds, 8 views x 64 grasps per step (official), 3,000 steps.
* ``gpu``: the official sizes (512-d features, 40,000 points), 8 views x 64 grasps, 20,000 steps, 4 workers.

All use the official optimiser settings: lr 1e-3 (Adam; AdamW without weight decay here), cosine decay
(to 1e-7 on gpu), grad-norm clip 10.
"""

from dataclasses import dataclass, field, replace
from pathlib import Path

import torch

from cadgrasp.data.datasets import GraspPoseConfig, GraspPoseDataset, ViewCloudConfig
from cadgrasp.errors import ConfigError, InputError
from cadgrasp.models.inputs import frozen_scene_net
from cadgrasp.models.scene_net import SceneNet, SceneNetConfig
from cadgrasp.models.wrist_diffusion import WristDiffusion, WristDiffusionConfig
from cadgrasp.training.presets import CI, CPU, GPU, POINT_CLOUD, TrainPreset

BATCH_KEYS = (
    "points",
    "pixel_index",
    "image_hw",
    "height",
    "seed_index",
    "seed_point",
    "R_camera_ibs",
    "joints",
    "grasp_valid",
)
"""What a batch of the wrist task holds (stacked along a new first axis), plus ``t_camera_wrist`` (B, K, 3)."""


@dataclass(frozen=True)
class WristDataConfig:
    grasps: GraspPoseConfig = field(default_factory=GraspPoseConfig)
    """The views, their grasps and the assignment rule (official 64 grasps per view)."""
    scene_weights: str | None = "scene_net"
    """The frozen scene network: a model folder (``cadgrasp train scene`` run) or ``scene_net`` (shipped
    default weights); None only with ``random_scene``."""
    random_scene: SceneNetConfig | None = None
    """With ``scene_weights`` None: a randomly initialised scene network of this config (tests and ``ci``)."""
    random_scene_seed: int = 0
    """torch seed of the random scene network's initialisation."""

    def __post_init__(self) -> None:
        if (self.scene_weights is None) == (self.random_scene is None):
            raise ConfigError(
                "WristDataConfig",
                "scene_weights",
                self.scene_weights,
                "give exactly one of scene_weights (a scene-net run folder, or 'scene_net' for the shipped weights) "
                "and random_scene (a SceneNetConfig, for tests)",
            )


class WristTask:
    """The ``wrist`` training task (:class:`cadgrasp.training.TrainTask`)."""

    name = "wrist"
    loss_weight = "valid_grasps"
    """The loss is a mean over the valid grasps: data-parallel ranks weight their losses by this count."""
    presets: dict[str, tuple[WristDiffusionConfig, WristDataConfig, TrainPreset]] = {
        "ci": (
            WristDiffusionConfig(feature_dim=8, hidden_dims=(32, 16), joint_hidden=16, ode_steps=20, fast_steps=4),
            WristDataConfig(
                GraspPoseConfig(ViewCloudConfig(n_points=2000), grasps_per_view=16),
                scene_weights=None,
                random_scene=SceneNetConfig(width=4, depth=2, feature_dim=8),
            ),
            replace(CI, **POINT_CLOUD),
        ),
        "cpu": (
            WristDiffusionConfig(feature_dim=128),
            WristDataConfig(GraspPoseConfig(ViewCloudConfig(n_points=20_000)), scene_weights="scene_net"),
            replace(CPU, **POINT_CLOUD, steps=3000, batch_size=8),
        ),
        "gpu": (
            WristDiffusionConfig(feature_dim=512),
            WristDataConfig(GraspPoseConfig(ViewCloudConfig(n_points=40_000)), scene_weights="scene_net"),
            replace(GPU, **POINT_CLOUD),
        ),
    }

    def __init__(self) -> None:
        self.scene_net: SceneNet | None = None
        """The frozen scene network of the last ``build_dataset`` (the trainer builds the dataset once)."""

    def build_model(self, model_config: WristDiffusionConfig) -> WristDiffusion:
        return WristDiffusion(model_config)

    def build_dataset(
        self, data_dir: Path, dataset_config: WristDataConfig, split_scenes: tuple[str, ...] | None
    ) -> GraspPoseDataset:
        g = dataset_config.grasps
        if split_scenes is not None:
            g = replace(g, cloud=replace(g.cloud, scenes=tuple(split_scenes)))
        self.scene_net = load_scene_net(dataset_config)
        return GraspPoseDataset(data_dir, g)

    def collate(self, items: list[dict]) -> dict[str, torch.Tensor]:
        return collate_grasps(items)

    def loss(self, model: WristDiffusion, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        scene = self._scene_on(batch["points"].device)
        if scene.feature_dim != model.config.feature_dim:
            raise InputError(
                f"the frozen scene network gives {scene.feature_dim}-d features but the wrist model takes "
                f"{model.config.feature_dim}: set model.feature_dim={scene.feature_dim} or use another scene_weights"
            )
        with torch.no_grad():
            out = scene(batch["points"], batch["pixel_index"], batch["image_hw"][0], height=batch.get("height"))
            f = seed_features(out.features, batch)
        return wrist_loss_terms(model, batch, f)

    def _scene_on(self, device: torch.device) -> SceneNet:
        if self.scene_net is None:
            raise InputError("the wrist task has no scene network: call build_dataset first (the trainer does)")
        if next(self.scene_net.parameters()).device != device:
            self.scene_net.to(device)
        return self.scene_net


def collate_grasps(items: list[dict]) -> dict[str, torch.Tensor]:
    """Stack :data:`BATCH_KEYS`: points (B, N, 3), pixel_index (B, N), image_hw (B, 2), seed_index (B, K),
    seed_point (B, K, 3), R_camera_ibs (B, K, 3, 3), joints (B, K, J), grasp_valid (B, K); and
    t_camera_wrist (B, K, 3) [m] from T_camera_wrist (camera' frame throughout)."""
    sizes = {tuple(it["image_hw"].tolist()) for it in items}
    if len(sizes) > 1:
        raise InputError(f"views of several image sizes in one batch ({sorted(sizes)}); render the dataset at one size")
    out = {k: torch.stack([it[k] for it in items]) for k in BATCH_KEYS}
    out["t_camera_wrist"] = torch.stack([it["T_camera_wrist"][:, :3, 3] for it in items])
    return out


def seed_features(features: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """The per-point features (B, N, C) gathered at the batch's ``seed_index`` (B, K): (B, K, C) float32."""
    idx = batch["seed_index"]
    return features.gather(1, idx[..., None].expand(*idx.shape, features.shape[-1])).float()


def wrist_loss_terms(model: WristDiffusion, batch: dict[str, torch.Tensor], f: torch.Tensor) -> dict[str, torch.Tensor]:
    """The wrist loss over the batch's valid grasps from seed features f (B, K, C): ``loss`` (optimised) and the
    detached ``diffusion``, ``joint``, ``valid_grasps``. Each view's steps and noise come from its
    ``batch["sample_seeds"]`` generator (torch's global generator without them: a direct call); a batch without
    a valid grasp gives a zero loss that still reaches every weight."""
    valid = batch["grasp_valid"].reshape(-1)
    if not bool(valid.any()):
        zero = sum((p * 0).sum() for p in model.parameters())
        return {"loss": zero, "diffusion": zero.detach(), "joint": zero.detach(), "valid_grasps": zero.detach()}
    seeds = batch.get("sample_seeds")
    if seeds is None:
        C = f.shape[-1]
        out = model.loss(
            f.reshape(-1, C)[valid],
            batch["seed_point"].reshape(-1, 3)[valid],
            batch["R_camera_ibs"].reshape(-1, 3, 3)[valid],
            batch["t_camera_wrist"].reshape(-1, 3)[valid],
            batch["joints"].reshape(-1, batch["joints"].shape[-1])[valid],
        )
    else:
        out = per_view_loss(model, batch, f, seeds)
    out["valid_grasps"] = valid.sum().to(torch.float32)
    return {k: v if k == "loss" else v.detach() for k, v in out.items()}


def per_view_loss(
    model: WristDiffusion, batch: dict[str, torch.Tensor], f: torch.Tensor, seeds: list[int]
) -> dict[str, torch.Tensor]:
    """The loss with each view's diffusion steps and noise drawn from its own ``sample_seeds`` generator, so
    a view gets the same noise in whichever process (and batch share) it is trained: the terms are the
    means over all valid grasps of the batch, as one call on the whole batch would give.
    f (B, K, C) seed features."""
    if len(seeds) != f.shape[0]:
        raise InputError(f"batch['sample_seeds'] holds {len(seeds)} seeds for {f.shape[0]} views; one per view")
    parts, counts = [], []
    for b, s in enumerate(seeds):
        v = batch["grasp_valid"][b]
        n = int(v.sum())
        if n == 0:
            continue
        parts.append(
            model.loss(
                f[b][v],
                batch["seed_point"][b][v],
                batch["R_camera_ibs"][b][v],
                batch["t_camera_wrist"][b][v],
                batch["joints"][b][v],
                generator=torch.Generator().manual_seed(int(s)),
            )
        )
        counts.append(n)
    total = sum(counts)
    return {k: sum(p[k] * (c / total) for p, c in zip(parts, counts, strict=True)) for k in parts[0]}


def load_scene_net(config: WristDataConfig) -> SceneNet:
    """The frozen scene network of ``config``: loaded (or randomly initialised), eval mode, no gradients."""
    return frozen_scene_net(config.scene_weights, config.random_scene, config.random_scene_seed)


TASK = WristTask()
