"""Training task ``scene``: the scene network (:class:`cadgrasp.models.scene_net.SceneNet`) on
:class:`cadgrasp.data.datasets.ViewCloudDataset` views, with DexGraspNet 2.0's objectness + graspness losses.

    cadgrasp train scene DATA --preset ci|cpu|gpu --out RUN

Presets (model config, dataset config, training settings):

* ``ci``: a 4-channel, 2-level network on 2,000-point clouds, 6 steps of 2 views: seconds on CPU.
* ``cpu`` (the shipped default weights): width 16, 4 levels, 128-d features (1.54 M parameters), 20,000-point
  clouds, batch 4, 2,000 steps. A step (forward + backward + AdamW, data excluded) costs 0.80-0.90 s of CPU time on
  one thread, so 2,000 steps are ~30 min on an idle core; on the shared 2-core machine at load 9-11 it took
  1.8 s wall (1 thread), 3.0 s with the trainer's data loading (cold cache). ``scripts/bench_scene_net.py``.
* ``cpu_height`` (with ``--init`` of a ``cpu`` network: the shipped scene network's objectness): the ``cpu``
  network with its backbone and heads frozen and a height head added (``SceneNetConfig.height_head``), 300
  steps: only the objectness moves, so the wrist model trained on its features stays valid.
* ``gpu``: width 32 (MinkUNet14D's stem), 512-d features (official), 40,000 points (official), batch 8 (official),
  bf16 autocast, 4 loader workers.

All use the official optimiser settings where they apply: lr 1e-3 (Adam in the official code; AdamW here with no
weight decay, which is Adam), cosine decay, grad-norm clip 10.

``has_graspness`` (the official per-view flag, 1 when the view's graspness file exists) is 1 for views whose
label was made from at least one grasp: a scene without a grasp file gets an all-zero label, which says
"unknown", not "nothing graspable", so its graspness term is dropped (its objectness still trains).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch

from cadgrasp.data.datasets import ViewCloudConfig, ViewCloudDataset
from cadgrasp.errors import InputError
from cadgrasp.models.scene_net import SceneNet, SceneNetConfig
from cadgrasp.training.presets import CI, CPU, GPU, POINT_CLOUD, TrainPreset

BATCH_KEYS = ("points", "pixel_index", "image_hw", "height", "objectness", "graspness", "has_graspness")
"""What a batch of the scene task holds (each stacked along a new first axis)."""


class SceneViewDataset(ViewCloudDataset):
    """:class:`ViewCloudDataset` samples plus ``has_graspness`` () float32: 1 when the view's label holds grasps."""

    def sample(self, index: int, epoch: int = 0) -> dict[str, torch.Tensor]:
        out = super().sample(index, epoch)
        if self.cfg.labels:
            out["has_graspness"] = view_has_graspness(self, index)
        return out


def view_has_graspness(dataset: ViewCloudDataset, index: int) -> torch.Tensor:
    """() float32: 1 when the graspness label of the dataset's view ``index`` was made from at least one grasp."""
    item = dataset.items[index]
    label = dataset.cache.graspness(dataset.layout.graspness(item.scene, item.view))
    return torch.tensor(float(label.num_grasps > 0))


class SceneTask:
    """The ``scene`` training task (:class:`cadgrasp.training.TrainTask`)."""

    name = "scene"
    sync_batchnorm = True
    """Under torchrun the network's BatchNorm layers normalise over the global batch (``SyncBatchNorm``): one
    forward a step on every rank, so the reductions match."""
    presets: dict[str, tuple[SceneNetConfig, ViewCloudConfig, TrainPreset]] = {
        "ci": (
            SceneNetConfig(width=4, depth=2, feature_dim=8),
            ViewCloudConfig(n_points=2000),
            replace(CI, **POINT_CLOUD),
        ),
        "cpu": (
            SceneNetConfig(width=16, depth=4, feature_dim=128),
            ViewCloudConfig(n_points=20_000),
            replace(CPU, **POINT_CLOUD),
        ),
        "cpu_height": (
            SceneNetConfig(width=16, depth=4, feature_dim=128, height_head=True, freeze_backbone=True),
            ViewCloudConfig(n_points=20_000),
            replace(CPU, **POINT_CLOUD, steps=300, lr=3e-3, warmup_steps=20, lr_min=1e-5, checkpoint_every=100),
        ),
        "gpu": (
            SceneNetConfig(width=32, depth=4, feature_dim=512),
            ViewCloudConfig(n_points=40_000),
            replace(GPU, **POINT_CLOUD, precision="bf16"),
        ),
    }

    def build_model(self, model_config: SceneNetConfig) -> SceneNet:
        return SceneNet(model_config)

    def build_dataset(
        self, data_dir: Path, dataset_config: ViewCloudConfig, split_scenes: tuple[str, ...] | None
    ) -> SceneViewDataset:
        if not dataset_config.labels:
            raise InputError("the scene task trains on graspness labels: use a ViewCloudConfig with labels=True")
        if split_scenes is not None:
            dataset_config = replace(dataset_config, scenes=tuple(split_scenes))
        return SceneViewDataset(data_dir, dataset_config)

    def collate(self, items: list[dict]) -> dict[str, torch.Tensor]:
        """Stack :data:`BATCH_KEYS` of the samples: points (B, N, 3), pixel_index (B, N), image_hw (B, 2), ..."""
        sizes = {tuple(it["image_hw"].tolist()) for it in items}
        if len(sizes) > 1:
            raise InputError(
                f"views of several image sizes in one batch ({sorted(sizes)}); render the dataset at one size"
            )
        return {k: torch.stack([it[k] for it in items]) for k in BATCH_KEYS if k in items[0]}

    def loss(self, model: SceneNet, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out = model(
            batch["points"], batch["pixel_index"], batch["image_hw"][0], with_features=False, height=batch.get("height")
        )
        return model.loss(out, batch["objectness"], batch["graspness"], batch.get("has_graspness"))


TASK = SceneTask()
