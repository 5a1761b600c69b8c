"""The generic training settings (:class:`TrainPreset`) and the contract each model's task follows (:class:`TrainTask`).

A task names a model kind's training: how to build the model and the dataset from their configs, how to
batch samples and what loss to optimize. Its ``presets`` map a name (at least ``ci``, ``cpu``, ``gpu``) to
the three configs it trains with: ``(model config, dataset config, TrainPreset)``.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

import torch
from torch.utils.data import Dataset

from cadgrasp.errors import ConfigError
from cadgrasp.models.pretrained import PretrainedModel


@dataclass(frozen=True)
class TrainPreset:
    """Optimizer, schedule and bookkeeping of one training run (model and data have their own configs)."""

    steps: int
    """Optimizer steps of the whole run (the cosine schedule spans them)."""
    batch_size: int
    """Samples per step (a dataset smaller than this gives one batch of all of it per epoch)."""
    lr: float
    """Peak learning rate of AdamW, reached at the end of the warmup."""
    weight_decay: float = 0.01
    """AdamW's decoupled weight decay (torch's default 0.01)."""
    grad_clip: float = 1.0
    """Gradient-norm clip (0 disables it); NaN/inf gradient entries are zeroed first, as the official code."""
    warmup_steps: int = 0
    """Linear warmup from lr / warmup_steps to lr over this many steps (capped at ``steps``)."""
    lr_min: float = 0.0
    """Cosine decay from lr to this value at the last step."""
    ema_decay: float | None = None
    """Exponential moving average of the weights (saved as the model) with this decay; None: no EMA."""
    seed: int = 0
    """Run seed: weight init, the epochs' sample order, dropout and diffusion noise all derive from it."""
    log_every: int = 10
    """Steps between two lines of metrics.jsonl (each the mean over those steps)."""
    checkpoint_every: int = 1000
    """Steps between two checkpoints (one is also written at the end and on Ctrl-C)."""
    num_workers: int = 0
    """DataLoader worker processes (0: load in the training process)."""
    precision: Literal["fp32", "bf16"] = "fp32"
    """fp32, or bf16 autocast of the forward pass (CPU or CUDA); weights and optimizer stay fp32."""

    def __post_init__(self) -> None:
        def need(field: str, ok: bool, allowed: str) -> None:
            if not ok:
                raise ConfigError("TrainPreset", field, getattr(self, field), allowed)

        for f in ("steps", "batch_size", "log_every", "checkpoint_every"):
            v = getattr(self, f)
            need(f, isinstance(v, int) and not isinstance(v, bool) and v >= 1, "must be an integer >= 1")
        for f in ("warmup_steps", "num_workers", "seed"):
            v = getattr(self, f)
            need(f, isinstance(v, int) and not isinstance(v, bool) and v >= 0, "must be an integer >= 0")
        need("lr", _number(self.lr) and self.lr > 0, "must be a finite number > 0")
        need("lr_min", _number(self.lr_min) and 0 <= self.lr_min <= self.lr, "must be in [0, lr]")
        need("weight_decay", _number(self.weight_decay) and self.weight_decay >= 0, "must be >= 0")
        need("grad_clip", _number(self.grad_clip) and self.grad_clip >= 0, "must be >= 0 (0: no clipping)")
        need(
            "ema_decay",
            self.ema_decay is None or (_number(self.ema_decay) and 0 < self.ema_decay < 1),
            "must be None (no EMA) or in (0, 1), e.g. 0.999",
        )
        need("precision", self.precision in ("fp32", "bf16"), "must be 'fp32' or 'bf16'")


def _number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and float("-inf") < x < float("inf")


CI = TrainPreset(steps=6, batch_size=2, lr=1e-3, log_every=2, checkpoint_every=3)
"""The base of every task's ``ci`` preset (seconds); each task's presets are these bases with ``replace()``."""
CPU = TrainPreset(steps=2000, batch_size=4, lr=1e-3, warmup_steps=50, lr_min=1e-6, log_every=10, checkpoint_every=250)
"""The base of the ``cpu`` presets (the shipped default weights, trained on 2 cores)."""
GPU = TrainPreset(
    steps=20_000,
    batch_size=8,
    lr=1e-3,
    warmup_steps=200,
    lr_min=1e-7,
    log_every=50,
    checkpoint_every=1000,
    num_workers=4,
)
"""The base of the ``gpu`` presets."""
POINT_CLOUD = {"weight_decay": 0.0, "grad_clip": 10.0}
"""What the point-cloud networks (scene network, wrist diffusion) train with on every preset: no weight decay (the
official code's Adam) and a loose gradient clip."""


@runtime_checkable
class TrainTask(Protocol):
    """One model kind's training, as :func:`cadgrasp.training.train` drives it.

    Randomness inside ``loss`` (diffusion times, noise) must come from torch's global generator (which the
    trainer seeds and checkpoints, so a resumed run is bit-identical) or from generators seeded with
    ``batch["sample_seeds"]`` (one int per sample of the batch, set by the trainer): per-sample draws make a
    ``torchrun`` run match a one-process run, since a sample gets its seed whichever rank trains it.

    Optional attribute ``loss_weight``: the name of a returned term counting what ``loss`` is a mean over
    when that count varies between batches (the wrist task's ``"valid_grasps"``); data-parallel ranks then
    weight their losses by it. Without it a rank's weight is its number of samples.

    Optional attribute ``sync_batchnorm`` (bool): under ``torchrun`` the model's BatchNorm layers normalise over
    the global batch (``cadgrasp.training.distributed.SyncBatchNorm``; the scene task). Only for a task whose
    every rank runs the same forward passes in the same order. Under ``torchrun`` the batch also holds
    ``batch["global_sum"]``, a function summing a list of floats over the ranks (the IBS task's voxel counts).

    Optional method ``memory_format(device) -> torch.memory_format | None``: the layout the model trains in on
    ``device`` (the IBS task: channels-last 3-D on the CPU); the trainer converts the model once, before the
    optimizer and the EMA see it. None: PyTorch's default.

    Optional method ``finalize(model, out, extra)``: called on the main rank after the final model is saved to
    ``out`` (with the EMA weights where there are), to write what else the run folder should hold (the
    ``scene_wrist`` task exports its two halves)."""

    name: str
    """The task's CLI name: ``"scene"``, ``"wrist"`` or ``"ibs"``."""
    presets: dict[str, tuple[Any, Any, TrainPreset]]
    """Preset name -> (model config, dataset config, training settings); at least ``ci``, ``cpu``, ``gpu``."""

    def build_model(self, model_config: Any) -> PretrainedModel: ...

    def build_dataset(self, data_dir: Path, dataset_config: Any, split_scenes: tuple[str, ...] | None) -> Dataset: ...

    def collate(self, items: list[dict]) -> dict[str, torch.Tensor]: ...

    def loss(self, model: PretrainedModel, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The terms of the loss on ``batch``; key ``"loss"`` (a scalar tensor) is optimized, the others logged."""
        ...
