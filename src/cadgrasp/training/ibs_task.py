"""Training task ``ibs``: the IBS occupancy diffusion (:class:`cadgrasp.models.ibs_diffusion.IBSDiffusion`) on
:class:`cadgrasp.data.datasets.IBSGridDataset` items (one view, ``ibs_per_item`` visible IBS each).

    cadgrasp train ibs DATA --preset ci|cpu|gpu --out RUN

A batch of ``batch_size`` items holds batch_size x ``ibs_per_item`` IBS (the official 4 items x 16 IBS = 64 per
GPU); the loss is the official weighted x0 loss with self-conditioning (``IBSDiffusion.loss``).

Presets (model config, dataset config, training settings):

* ``ci``: width 4 on the label grid (40^3), 2 IBS per item, 4 steps of one item: seconds on CPU.
* ``cpu`` (the shipped default weights): the CPU default width 8 with GroupNorm in fp32 (measured on this
  machine class, no AMX: bf16 autocast + channels_last_3d was 1.4-2x *slower* per step than fp32 for every
  norm, and GroupNorm fp32 the fastest of the three norms), 8 IBS per item, one item per step, lr 1e-3 with
  warmup and cosine decay, EMA 0.999.
* ``gpu``: the paper's width 32 with GroupNorm (official), 16 IBS per item, 4 items per step (64 IBS, the official
  per-GPU batch), bf16, 4 loader workers, EMA 0.999; lr 2e-4 (official 6e-5 over 130 epochs on 8 GPUs: a
  one-GPU run of minutes needs a larger step).
"""

from dataclasses import replace
from pathlib import Path

import torch

from cadgrasp.data.datasets import IBSGridConfig, IBSGridDataset
from cadgrasp.errors import InputError
from cadgrasp.models.ibs_diffusion import IBSDiffusion, IBSDiffusionConfig
from cadgrasp.training.presets import TrainPreset

CPU_WIDTH, CPU_NORM = 8, "group"
"""The CPU default UNet (measured with ``scripts/bench_ibs_unet.py unet``)."""


class IBSTask:
    """The ``ibs`` training task (:class:`cadgrasp.training.TrainTask`)."""

    name = "ibs"
    presets: dict[str, tuple[IBSDiffusionConfig, IBSGridConfig, TrainPreset]] = {
        "ci": (
            IBSDiffusionConfig(base_channels=4, fast_steps=2, sample_steps=4),
            IBSGridConfig(n_points=5000, ibs_per_item=2),
            TrainPreset(steps=4, batch_size=1, lr=1e-3, log_every=2, checkpoint_every=2),
        ),
        "cpu": (
            IBSDiffusionConfig(base_channels=CPU_WIDTH, norm=CPU_NORM),
            IBSGridConfig(ibs_per_item=8),
            TrainPreset(
                steps=1500,
                batch_size=1,
                lr=1e-3,
                warmup_steps=50,
                lr_min=1e-5,
                ema_decay=0.999,
                log_every=10,
                checkpoint_every=100,
            ),
        ),
        "gpu": (
            IBSDiffusionConfig(base_channels=32, norm="group"),
            IBSGridConfig(ibs_per_item=16),
            TrainPreset(
                steps=3000,
                batch_size=4,
                lr=2e-4,
                warmup_steps=100,
                lr_min=1e-6,
                ema_decay=0.999,
                log_every=20,
                checkpoint_every=500,
                num_workers=4,
                precision="bf16",
                seed=777,
            ),
        ),
    }

    def build_model(self, model_config: IBSDiffusionConfig) -> IBSDiffusion:
        return IBSDiffusion(model_config)

    def build_dataset(
        self, data_dir: Path, dataset_config: IBSGridConfig, split_scenes: tuple[str, ...] | None
    ) -> IBSGridDataset:
        if split_scenes is not None:
            dataset_config = replace(dataset_config, scenes=tuple(split_scenes))
        return IBSGridDataset(data_dir, dataset_config)

    def collate(self, items: list[dict]) -> dict[str, torch.Tensor]:
        """Items (M IBS each) -> target (B M, 2, R, R, R), condition (B M, 1, R, R, R), T_table_ibs (B M, 4, 4)."""
        shapes = {tuple(it["target"].shape[1:]) for it in items}
        if len(shapes) > 1:
            raise InputError(f"IBS grids of several shapes in one batch ({sorted(shapes)}); label with one grid")
        return {k: torch.cat([it[k] for it in items]) for k in ("target", "condition", "T_table_ibs")}

    def loss(self, model: IBSDiffusion, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        R = model.config.resolution
        if batch["target"].shape[-1] != R:
            raise InputError(
                f"the dataset's IBS grid is {batch['target'].shape[-1]}^3 but the model's is {R}^3; set "
                f"IBSDiffusionConfig.resolution to the label grid (`cadgrasp ibs DIR --resolution`)"
            )
        return model.loss(batch["target"], batch["condition"])


TASK = IBSTask()
