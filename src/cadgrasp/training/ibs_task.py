"""Training task ``ibs``: the IBS occupancy diffusion (:class:`cadgrasp.models.ibs_diffusion.IBSDiffusion`) on
:class:`cadgrasp.data.datasets.IBSGridDataset` items (one view, ``ibs_per_item`` visible IBS each).

    cadgrasp train ibs DATA --preset ci|cpu|gpu --out RUN

A batch of ``batch_size`` items holds batch_size x ``ibs_per_item`` IBS (the official 4 items x 16 IBS = 64 per
GPU); the loss is the official weighted x0 loss with self-conditioning (``IBSDiffusion.loss``): masked means
over all IBS of the global batch.

Per-sample draws (with the trainer's ``batch["sample_seeds"]``): each item's M IBS go through the UNet in
their own pass, whose diffusion times, noise and self-conditioning coin come from a generator of the item's
seed and whose dropout masks from torch's global generator reseeded with ``derive_seed(seed, "dropout")``
for that pass (and restored after it). So an item trains alike in whichever process and batch share it
lands: a ``torchrun`` run matches a one-process run number for number. The price is one UNet pass per item
instead of one per batch (the ``ci`` and ``cpu`` presets train one item a step, so only ``gpu`` pays), and
``norm="batch"`` normalises over one item's IBS (``IBSDiffusionConfig.norm``: "group" is the default).

Data parallel: the loss weight is ``ibs``, the number of IBS in this rank's share. The contact and thumb terms
are means over their voxels in the *global* batch: the ranks sum their voxel counts (``batch["global_sum"]``,
one all_reduce of 4 numbers a step) and a rank divides its sums by the global count times its share of the
IBS, so the ``ibs``-weighted mean of the ranks' losses, which the trainer's gradient reduction forms, is the
official per-batch loss of the whole global batch. One process: the official loss, exactly.

Presets (model config, dataset config, training settings):

* ``ci``: width 4 on the label grid (40^3), 2 IBS per item, 4 steps of one item: seconds on CPU (with the
  full-resolution skip and the hand prior, as ``cpu``).
* ``cpu`` (the shipped default weights): the CPU default width 8 with GroupNorm in fp32 (measured on this
  machine class, no AMX: bf16 autocast + channels_last_3d was 1.4-2x *slower* per step than fp32 for every
  norm, and GroupNorm fp32 the fastest of the three norms), 8 IBS per item, one item per step, lr 1e-3 with
  warmup and cosine decay, EMA 0.999; departures: the full-resolution skip and the LEAP hand-template prior
  (``IBSDiffusionConfig.hand_prior``, :mod:`cadgrasp.ibs.prior`).
* ``gpu``: the paper's width 32 with GroupNorm (official), 16 IBS per item, 4 items per step (64 IBS, the official
  per-GPU batch), bf16, 4 loader workers, EMA 0.999; lr 2e-4 (official 6e-5 over 130 epochs on 8 GPUs: a
  one-GPU run of minutes needs a larger step).
"""

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import torch

from cadgrasp.data.datasets import IBSGridConfig, IBSGridDataset
from cadgrasp.errors import InputError
from cadgrasp.kinematics.registry import DEFAULT_HAND
from cadgrasp.models.ibs_diffusion import IBSDiffusion, IBSDiffusionConfig, combine_ibs_loss
from cadgrasp.seeds import derive_seed
from cadgrasp.training.presets import CI, CPU, GPU, TrainPreset

CPU_WIDTH, CPU_NORM = 8, "group"
"""The CPU default UNet (measured with ``scripts/bench_ibs_unet.py unet``)."""


class IBSTask:
    """The ``ibs`` training task (:class:`cadgrasp.training.TrainTask`)."""

    name = "ibs"
    loss_weight = "ibs"
    """The loss is a mean over this many IBS (the items' IBS): data-parallel ranks weight their losses by it."""

    def memory_format(self, device: torch.device) -> torch.memory_format | None:
        """The UNet trains in the channels-last 3-D layout on the CPU: 2.53 -> 2.05 s per step at width 8, batch 8
        (docs/stage1.md); ``IBSDiffusion.loss_sums`` makes its inputs in the weights' layout."""
        return torch.channels_last_3d if device.type == "cpu" else None

    presets: dict[str, tuple[IBSDiffusionConfig, IBSGridConfig, TrainPreset]] = {
        "ci": (
            IBSDiffusionConfig(
                base_channels=4, fast_steps=2, sample_steps=4, full_res_skip=True, hand_prior=DEFAULT_HAND
            ),
            IBSGridConfig(n_points=5000, ibs_per_item=2),
            replace(CI, steps=4, batch_size=1, checkpoint_every=2),
        ),
        "cpu": (
            IBSDiffusionConfig(base_channels=CPU_WIDTH, norm=CPU_NORM, full_res_skip=True, hand_prior=DEFAULT_HAND),
            IBSGridConfig(ibs_per_item=8),
            replace(CPU, steps=1500, batch_size=1, lr_min=1e-5, ema_decay=0.999, checkpoint_every=100),
        ),
        "gpu": (
            IBSDiffusionConfig(base_channels=32, norm="group"),
            IBSGridConfig(ibs_per_item=16),
            replace(
                GPU,
                steps=3000,
                batch_size=4,
                lr=2e-4,
                warmup_steps=100,
                lr_min=1e-6,
                ema_decay=0.999,
                log_every=20,
                checkpoint_every=500,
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

    def loss(self, model: IBSDiffusion, batch: dict) -> dict[str, torch.Tensor]:
        """The loss of the batch (B M IBS of B items) and its terms; ``ibs``: the IBS count (the loss weight).

        With ``batch["sample_seeds"]`` (the trainer's; one per item) every item's draws are its own (module
        docstring); without (a direct call), one pass of the whole batch draws from torch's global generator."""
        target, condition = batch["target"], batch["condition"]
        R = model.config.resolution
        if target.shape[-1] != R:
            raise InputError(
                f"the dataset's IBS grid is {target.shape[-1]}^3 but the model's is {R}^3; set "
                f"IBSDiffusionConfig.resolution to the label grid (`cadgrasp ibs label DIR --resolution`)"
            )
        n = target.shape[0]
        seeds = batch.get("sample_seeds")
        if seeds is None:
            out = model.loss(target, condition)
        else:
            if not seeds or n % len(seeds):
                raise InputError(
                    f"batch['sample_seeds'] holds {len(seeds)} seeds for {n} IBS; one seed per item of M IBS each"
                )
            m = n // len(seeds)
            sums, counts = [], []
            for j, s in enumerate(seeds):
                part = slice(j * m, (j + 1) * m)
                with _global_rng_seeded(derive_seed(int(s), "dropout"), target.device):
                    sj, cj = model.loss_sums(target[part], condition[part], torch.Generator().manual_seed(int(s)))
                sums.append(sj)
                counts.append(cj)
            local = torch.stack(counts).sum(0)
            global_sum = batch.get("global_sum")
            totals = [float(n), *local.tolist()]
            if global_sum is not None:  # data parallel: every rank's counts (one all_reduce)
                totals = global_sum(totals)
            share = n / totals[0]
            denominators = torch.tensor([max(c, 1.0) * share for c in totals[1:]], dtype=torch.float64)
            out = combine_ibs_loss(torch.stack(sums).sum(0), denominators.to(target.device), model.config.loss_weights)
        out["ibs"] = torch.tensor(float(n))
        return {k: v if k == "loss" else v.detach() for k, v in out.items()}


@contextmanager
def _global_rng_seeded(seed: int, device: torch.device) -> Iterator[None]:
    """Torch's global generator of ``device`` (and the CPU's) seeded with ``seed`` inside, restored after: the
    dropout masks of one pass depend on that pass's seed alone, and the caller's random stream is untouched."""
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.default_generator.manual_seed(seed)
        if device.type == "cuda":
            with torch.cuda.device(device):
                torch.cuda.manual_seed(seed)
        yield


TASK = IBSTask()
