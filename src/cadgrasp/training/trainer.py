"""The generic training loop of every stage-1 model: :func:`train`.

A run folder ``RUN`` (``--out``) holds

- ``run.json``: the resolved settings (task, preset, model / dataset / training configs after overrides, data
  folder, scenes) and their sha256. A folder made with other settings is refused unless ``overwrite``;
- ``metrics.jsonl`` (:mod:`cadgrasp.training.metrics_log`) and ``loss.png`` (:mod:`cadgrasp.training.plot`);
- ``checkpoint/``: ``model.safetensors`` + ``config.json`` (the weights as they would be saved now, loadable
  with ``from_pretrained``) and ``trainer_state.pt`` (raw weights, optimizer, scheduler, EMA, step, RNG
  states, data-loader position, log accumulators), every ``checkpoint_every`` steps, at the end and on Ctrl-C;
- ``model.safetensors`` + ``config.json``: the final model (the EMA weights when the preset has EMA), with
  the run's facts under ``extra``.

**Determinism.** Weight init, each epoch's sample order (``derive_seed(seed, "order", epoch)``), the data
workers and torch's global generator (dropout, diffusion noise drawn in ``task.loss``) are seeded from the
preset's seed; datasets with ``set_epoch`` get the epoch before it starts. The checkpoint stores every
generator's state and the position inside the epoch, so a resumed run (``resume=True``) makes the same
steps, bit for bit on CPU, as one that was never stopped.

Each sample of a step also gets its own seed, ``derive_seed(seed, "sample", step, j)`` for position j of
the global batch, in ``batch["sample_seeds"]`` (a list of ints, one per sample of the batch): a task that
draws its noise per sample from these (the wrist and IBS tasks) draws the same noise whichever process trains
the sample. Under torchrun the batch also holds ``batch["global_sum"]``, a function from a list of floats to
their sums over the ranks, for a loss normalised by a count of the whole global batch (the IBS task's contact
voxels); every rank calls ``loss`` once a step, so such a collective is matched on every rank.

**Data parallel** (:mod:`cadgrasp.training.distributed`): under ``torchrun`` every rank builds the same
model and the same global batches; rank r trains on positions r, r + W, ... of each global batch of the
preset's ``batch_size`` (which W must divide), the gradients are summed over the ranks (each rank's loss
scaled by its share of the loss weight: the task's ``loss_weight`` term, e.g. valid grasps, or else its
sample count), so every rank takes the same optimizer and EMA step. Logged terms are the weighted means over
the ranks (the ``loss_weight`` term itself: the sum). Rank 0 alone writes the run folder and reports
progress; every rank loads the checkpoint, which holds the global step and the position in the epoch's
global batches, so a run resumes with any world size. With W > 1, torch's global generator (dropout,
noise a task draws from it) is reseeded at every step from ``derive_seed(seed, "step", step, "rank", r)``:
such draws agree with a one-process run only in distribution, while per-sample draws agree exactly.

The optimizer is AdamW; the learning rate warms up linearly, then follows a cosine to ``lr_min``.
Gradient entries that are NaN or inf are zeroed before the norm clip (as the official code does), and the
steps where that happened are counted in the log.
"""

import contextlib
import functools
import io
import json
import math
import random
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from cadgrasp.atomic import atomic_write_bytes, atomic_write_json
from cadgrasp.configs import build_config, config_hash, config_to_dict
from cadgrasp.errors import CadGraspError, ConfigError, FormatError, InputError, UnknownNameError
from cadgrasp.models.pretrained import PretrainedModel, model_folder, read_model_config
from cadgrasp.seeds import derive_seed
from cadgrasp.training import distributed as ddp
from cadgrasp.training.metrics_log import MetricsLog, read_metrics, truncate_after
from cadgrasp.training.plot import plot_loss_curves
from cadgrasp.training.presets import TrainPreset, TrainTask

RUN_FORMAT = "cadgrasp.train_run"
RUN_VERSION = 1
STATE_FILE = "trainer_state.pt"
RUN_FILES = ("run.json", "metrics.jsonl", "loss.png", "model.safetensors", "config.json", "checkpoint")
"""What a run folder holds; ``overwrite`` removes these and nothing else."""

Progress = Callable[[int, int, str], None]
"""``progress(step, steps, note)`` after every step (the CLI passes :func:`cadgrasp.cli._common.progress_bar`)."""

__all__ = ["TrainPreset", "TrainTask", "TrainingInterrupted", "resolve_preset", "train"]


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped a run after its checkpoint was written; rerun the same command with ``--resume``."""

    def __init__(self, step: int, steps: int, checkpoint: Path) -> None:
        self.step, self.steps, self.checkpoint = step, steps, checkpoint
        super().__init__(
            f"interrupted at step {step} of {steps}; checkpoint in {checkpoint}; continue with the same command "
            "and --resume"
        )


# ----------------------------------------------------------------------------------------------------
# Settings
def resolve_preset(
    task: TrainTask, preset_name: str, steps: int | None = None, overrides: dict[str, Any] | None = None
) -> tuple[Any, Any, TrainPreset]:
    """The (model config, dataset config, TrainPreset) of ``task``'s preset, with ``steps`` and ``overrides``.

    ``overrides`` keys: ``"model.<field>"``, ``"data.<field>"``, or a TrainPreset field (``"lr"`` or
    ``"train.lr"``); each config is rebuilt through its dataclass, so every value is validated."""
    if preset_name not in task.presets:
        raise UnknownNameError(f"preset of training task {task.name!r}", preset_name, list(task.presets))
    model_cfg, data_cfg, preset = task.presets[preset_name]
    groups: dict[str, dict[str, Any]] = {"model": {}, "data": {}, "train": {}}
    for key, value in (overrides or {}).items():
        head, _, field = key.partition(".")
        if not field:
            head, field = "train", key
        if head not in groups:
            raise InputError(f"override {key!r}: prefix must be model., data. or train. (or a TrainPreset field)")
        groups[head][field] = value
    if steps is not None:
        groups["train"]["steps"] = steps
    out = []
    for name, cfg in (("model", model_cfg), ("data", data_cfg), ("train", preset)):
        kw = groups[name]
        if kw:
            fields = set(config_to_dict(cfg))
            bad = sorted(set(kw) - fields)
            if bad:
                raise InputError(
                    f"override {name}.{bad[0]}: {type(cfg).__name__} has no such field; "
                    f"fields: {', '.join(sorted(fields))}"
                )
            cfg = build_config(type(cfg), kw, base=cfg)
        out.append(cfg)
    return out[0], out[1], out[2]


class WarmupCosine:
    """LR factor at step s: linear warmup to 1 over ``warmup`` steps, then a cosine to ``min_ratio`` at ``steps``.

    A class (not a lambda) so that LambdaLR's state dict holds its fields and a checkpoint restores them."""

    def __init__(self, warmup: int, steps: int, min_ratio: float) -> None:
        self.warmup, self.steps, self.min_ratio = min(warmup, steps), steps, min_ratio

    def __call__(self, s: int) -> float:
        if s < self.warmup:
            return (s + 1) / self.warmup
        span = max(1, self.steps - self.warmup - 1)
        p = min(1.0, (s - self.warmup) / span)
        return self.min_ratio + (1 - self.min_ratio) * 0.5 * (1 + math.cos(math.pi * p))


def epoch_batches(n: int, batch_size: int, seed: int, epoch: int) -> list[list[int]]:
    """The batches of sample indices of ``epoch``: a seeded permutation cut into full batches (the remainder
    is dropped so every step sees ``batch_size`` samples; a set smaller than a batch is one batch)."""
    g = torch.Generator().manual_seed(derive_seed(seed, "order", epoch))
    perm = torch.randperm(n, generator=g).tolist()
    if n < batch_size:
        return [perm]
    return [perm[i : i + batch_size] for i in range(0, n - batch_size + 1, batch_size)]


def dataset_scenes(dataset: Any) -> list[str] | None:
    """The scene names a dataset draws from (its ``items[i].scene`` or ``scenes``), or None if it does not say."""
    items = getattr(dataset, "items", None)
    if isinstance(items, list | tuple) and items and hasattr(items[0], "scene"):
        return sorted({str(i.scene) for i in items})
    scenes = getattr(dataset, "scenes", None)
    if isinstance(scenes, list | tuple) and all(isinstance(s, str) for s in scenes):
        return sorted(set(scenes))
    return None


# ----------------------------------------------------------------------------------------------------
# State that a checkpoint carries
class EMA:
    """Exponential moving average of a model's state dict, kept apart from the model.

    The decay is ``min(decay, (1 + n) / (10 + n))`` after n updates: without that warmup a 0.999 average of
    a short run would still be mostly the random init it started from."""

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        self.decay = decay
        self.updates = 0
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        for k, v in model.state_dict().items():
            s = self.shadow[k]
            if s.is_floating_point():
                s.lerp_(v.detach(), 1.0 - d)
            else:  # counters (BatchNorm's num_batches_tracked): the live value
                s.copy_(v)

    def state_dict(self) -> dict[str, Any]:
        return {"decay": self.decay, "updates": self.updates, "shadow": self.shadow}

    def load_state_dict(self, st: dict[str, Any]) -> None:
        self.decay, self.updates = st["decay"], st["updates"]
        for k, v in st["shadow"].items():
            self.shadow[k].copy_(v)


def _rng_state(device: torch.device) -> dict[str, Any]:
    # numpy's legacy global stream too: a task or library that still draws from it stays reproducible.
    kind, keys, pos, has_gauss, cached = np.random.get_state()  # noqa: NPY002
    st = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": kind,
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached": float(cached),
        },
        "python": random.getstate(),
    }
    if device.type == "cuda":
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def _set_rng_state(st: dict[str, Any], device: torch.device) -> None:
    torch.set_rng_state(st["torch"])
    n = st["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))  # noqa: NPY002
    random.setstate(st["python"])
    if device.type == "cuda" and "cuda" in st:
        torch.cuda.set_rng_state_all(st["cuda"])


def _seed_all(seed: int, *keys: str | int) -> None:
    torch.manual_seed(derive_seed(seed, *keys, "torch"))
    np.random.seed(derive_seed(seed, *keys, "numpy") % 2**32)  # noqa: NPY002
    random.seed(derive_seed(seed, *keys, "python"))


def _worker_init(seed: int, epoch: int, worker_id: int) -> None:
    # Ctrl-C is for the training process: it finishes the step and checkpoints, so workers must not die first.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    np.random.seed(derive_seed(seed, "worker", epoch, worker_id) % 2**32)  # noqa: NPY002
    random.seed(derive_seed(seed, "worker", epoch, worker_id))


@contextlib.contextmanager
def _stop_on_sigint() -> Iterator[dict[str, bool]]:
    """``flag["stop"]`` turns True on the first Ctrl-C (the loop then checkpoints and stops); a second
    Ctrl-C interrupts at once. Outside the main thread signals cannot be caught: Ctrl-C then acts as usual."""
    flag = {"stop": False}
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum: int, frame: Any) -> None:
        if flag["stop"]:
            raise KeyboardInterrupt
        flag["stop"] = True

    old = signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, old if old is not None else signal.SIG_DFL)


@contextlib.contextmanager
def _weights(model: torch.nn.Module, state: dict[str, torch.Tensor] | None) -> Iterator[None]:
    """Temporarily load ``state`` (the EMA weights) into ``model``; None: the model as it is."""
    if state is None:
        yield
        return
    live = {k: v.detach().clone() for k, v in model.state_dict().items()}
    model.load_state_dict(state)
    try:
        yield
    finally:
        model.load_state_dict(live)


@dataclass
class _Log:
    """Sums since the last metrics line (checkpointed, so a resumed run writes the same lines)."""

    sums: dict[str, float]
    steps: int = 0
    samples: int = 0
    nonfinite: int = 0
    t0: float = 0.0

    def state(self) -> dict[str, Any]:
        return {"sums": dict(self.sums), "steps": self.steps, "samples": self.samples, "nonfinite": self.nonfinite}


# ----------------------------------------------------------------------------------------------------
# The run folder
def _check_run_folder(out: Path, settings: dict, sha: str, resume: bool, overwrite: bool) -> None:
    from cadgrasp.formats.manifest import config_diff

    if out.exists() and not out.is_dir():
        raise CadGraspError(f"--out {out}: is a file; give a folder for the run")
    run_json = out / "run.json"
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not run_json.is_file():
        raise CadGraspError(
            f"--out {out}: the folder is not empty and holds no training run (no run.json); pick a new --out folder"
        )
    old = _read_run_json(run_json)
    if overwrite:
        for name in RUN_FILES:
            p = out / name
            if p.is_dir():
                shutil.rmtree(p)
            else:
                p.unlink(missing_ok=True)
        return
    if old["settings_sha256"] != sha:
        diff = config_diff(old["settings"], settings)
        raise CadGraspError(
            f"--out {out} holds a run made with other settings (differing: {', '.join(diff) or 'code version'}); "
            "rerun with its settings to continue it, pass --overwrite to start over, or pick a new --out folder"
        )
    # Same settings: continue only when asked (a run with no checkpoint yet has nothing to lose: start over).
    if not resume and (out / "checkpoint" / STATE_FILE).is_file():
        where = "a finished run" if (out / "config.json").is_file() else "a run in progress"
        raise CadGraspError(
            f"--out {out} holds {where} with these settings; pass --resume to continue it or --overwrite to start over"
        )


def _read_run_json(path: Path) -> dict[str, Any]:
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: not valid JSON ({exc}); pass --overwrite to start the run over") from None
    if not isinstance(meta, dict) or meta.get("format") != RUN_FORMAT or meta.get("version") != RUN_VERSION:
        raise FormatError(
            f"{path}: not a version-{RUN_VERSION} {RUN_FORMAT} file; pass --overwrite to start the run over"
        )
    return meta


def _load_state(path: Path) -> dict[str, Any]:
    try:
        return torch.load(io.BytesIO(path.read_bytes()), map_location="cpu", weights_only=True)
    except Exception as exc:  # a torn or foreign file: the message says how to go on
        raise FormatError(
            f"{path}: cannot read the checkpoint ({type(exc).__name__}: {exc}); pass --overwrite to start over"
        ) from None


# ----------------------------------------------------------------------------------------------------
def train(
    task: TrainTask,
    data_dir: str | Path,
    preset_name: str,
    out_dir: str | Path,
    steps: int | None = None,
    device: str | torch.device = "cpu",
    resume: bool = False,
    overwrite: bool = False,
    overrides: dict[str, Any] | None = None,
    scenes: tuple[str, ...] | None = None,
    progress: Progress | None = None,
    init: str | Path | None = None,
) -> dict[str, Any]:
    """Train ``task``'s model on the dataset folder ``data_dir`` with preset ``preset_name`` into ``out_dir``.

    ``steps`` replaces the preset's step count; ``overrides`` as :func:`resolve_preset`; ``scenes`` limits
    the dataset to those scene names; ``init`` starts the model from the weights of a model folder (or a
    shipped kind's name, e.g. ``ibs_diffusion``) instead of its random initialisation: fine-tuning, as data
    grows, without paying for the steps already trained (the optimiser and schedule start afresh).
    ``resume`` continues from ``out_dir/checkpoint`` (a folder without one
    starts from step 0); ``overwrite`` discards a run made there before. Ctrl-C writes a checkpoint and raises
    :class:`TrainingInterrupted`. Returns a JSON-able summary (steps, wall time, samples/s, losses, files).

    Under ``torchrun`` (``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK`` set) every process calls this with the same
    arguments and they train as one data-parallel run (module docstring); ``progress`` is called on rank 0 only.
    """
    if torch.device(device).type == "cuda" and not torch.cuda.is_available():
        raise CadGraspError(f"device {device}: no CUDA device is available to torch here; use cpu")
    world, dev = ddp.init_world(device)
    try:
        return _train(
            world,
            task,
            data_dir,
            preset_name,
            out_dir,
            steps,
            dev,
            resume,
            overwrite,
            overrides,
            scenes,
            progress,
            init,
        )
    finally:
        ddp.close_world(world)


def _train(
    world: ddp.World,
    task: TrainTask,
    data_dir: str | Path,
    preset_name: str,
    out_dir: str | Path,
    steps: int | None,
    dev: torch.device,
    resume: bool,
    overwrite: bool,
    overrides: dict[str, Any] | None,
    scenes: tuple[str, ...] | None,
    progress: Progress | None,
    init: str | Path | None,
) -> dict[str, Any]:
    """One run, in its steps: settle the run folder, build model and data, restore a checkpoint, loop, finish."""
    model_cfg, data_cfg, preset = resolve_preset(task, preset_name, steps, overrides)
    run = _Run(world, task, preset_name, model_cfg, data_cfg, preset, Path(data_dir).resolve(), Path(out_dir), dev)
    run.settle_folder(scenes, init, resume, overwrite)
    run.build(scenes, init)
    run.restore(resume)
    run.loop(progress if world.main else None)
    return run.finish()


@dataclass
class _Position:
    """Where a run stands (checkpointed with the weights, so a resumed run continues bit for bit)."""

    step: int = 0
    epoch: int = 0
    batch: int = 0
    """Index of the next batch in the epoch's batch list."""
    elapsed_s: float = 0.0
    """Seconds spent in training steps, over every session of the run."""
    samples_total: int = 0


class _Run:
    """The state of one training run and its steps (``_train``)."""

    def __init__(
        self,
        world: ddp.World,
        task: TrainTask,
        preset_name: str,
        model_cfg: Any,
        data_cfg: Any,
        preset: TrainPreset,
        data_dir: Path,
        out: Path,
        dev: torch.device,
    ) -> None:
        self.world, self.task, self.preset_name, self.preset = world, task, preset_name, preset
        self.model_cfg, self.data_cfg, self.data_dir, self.out, self.dev = model_cfg, data_cfg, data_dir, out, dev
        self.ckpt_dir = out / "checkpoint"
        self.state_path = self.ckpt_dir / STATE_FILE
        self.pos = _Position()
        self.acc = _Log(sums={})
        self.resumed_from: int | None = None

    # ------------------------------------------------------------------------------------------------ steps
    def settle_folder(
        self, scenes: tuple[str, ...] | None, init: str | Path | None, resume: bool, overwrite: bool
    ) -> None:
        """The run's settings and their hash; refuses a folder made with other settings (rank 0 removes an old run
        when ``overwrite``)."""
        self.settings = {
            "task": self.task.name,
            "preset": self.preset_name,
            "model": config_to_dict(self.model_cfg),
            "data": config_to_dict(self.data_cfg),
            "train": config_to_dict(self.preset),
            "data_dir": str(self.data_dir),
            "scenes": list(scenes) if scenes is not None else None,
        }
        self.init_record = None
        if init is not None:  # only then a key: runs without it keep their settings hash
            self.init_record = init_source(init)
            self.settings["init"] = self.init_record
        self.sha = config_hash(self.settings)
        # Every rank runs the read-only checks (so a refusal is raised by all, none waits on the others); only
        # rank 0 removes an old run (``overwrite``).
        if self.world.main or not overwrite:
            _check_run_folder(self.out, self.settings, self.sha, resume, overwrite and self.world.main)

    def build(self, scenes: tuple[str, ...] | None, init: str | Path | None) -> None:
        """Model, dataset and trainable parameters; then the folder becomes a run (``run.json``), the optimizer,
        its schedule and the EMA are made, and the metrics log opened."""
        from cadgrasp.data.jobs import code_version

        task, world, dev, preset = self.task, self.world, self.dev, self.preset
        _seed_all(preset.seed, "init")
        model = task.build_model(self.model_cfg)
        if not isinstance(model, PretrainedModel):
            raise CadGraspError(
                f"task {task.name}: build_model returned a {type(model).__name__}, not a PretrainedModel"
            )
        model.to(dev)
        if world.distributed:
            if getattr(task, "sync_batchnorm", False):  # BatchNorm over the global batch, as in one process
                ddp.convert_sync_batchnorm(model)
            ddp.broadcast_module(model)
        # a task may train in another layout (the IBS UNet: channels-last on the CPU); before the optimizer and the
        # EMA copy the parameters, so their state follows it; checkpoints are saved contiguous either way
        layout = task.memory_format(dev) if hasattr(task, "memory_format") else None
        if layout is not None:
            model.to(memory_format=layout)
        dataset = task.build_dataset(self.data_dir, self.data_cfg, tuple(scenes) if scenes is not None else None)
        if init is not None:  # after the dataset: a task may start parts of its model there (scene_wrist's init_scene)
            load_init_weights(model, init)
        n = len(dataset)
        if n == 0:
            raise CadGraspError(f"{self.data_dir}: the {task.name} dataset holds no samples; check the folder's labels")
        ddp.check_batch_splits(
            min(n, preset.batch_size),
            world,
            f"the global batch (train.batch_size {preset.batch_size}, dataset of {n} samples)",
        )
        params = [p for p in model.parameters() if p.requires_grad]
        if not params:
            raise CadGraspError(f"task {task.name}: the model has no trainable parameters")
        # Only now, with model and data built, does the folder become a run (a bad dataset leaves it as it was).
        if world.main:
            atomic_write_json(
                self.out / "run.json",
                {
                    "format": RUN_FORMAT,
                    "version": RUN_VERSION,
                    "settings_sha256": self.sha,
                    "settings": self.settings,
                    "device": str(dev),
                    "world_size": world.size,
                    "cadgrasp_version": code_version(),
                },
            )
        ddp.barrier(world)  # the others read the checkpoint only once rank 0 has settled the folder
        self.model, self.dataset, self.n, self.params = model, dataset, n, params
        self.optimizer = torch.optim.AdamW(params, lr=preset.lr, weight_decay=preset.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, WarmupCosine(preset.warmup_steps, preset.steps, preset.lr_min / preset.lr)
        )
        self.ema = EMA(model, preset.ema_decay) if preset.ema_decay is not None else None
        self.log = MetricsLog(self.out / "metrics.jsonl")

    def restore(self, resume: bool) -> None:
        """Seed the training streams, then continue from the checkpoint when resuming (weights, optimizer, schedule,
        EMA, position, the running log sums and every random generator)."""
        _seed_all(self.preset.seed, "train")
        if resume and self.state_path.is_file():
            st = _load_state(self.state_path)
            self.model.load_state_dict(st["model"])
            self.optimizer.load_state_dict(st["optimizer"])
            self.scheduler.load_state_dict(st["scheduler"])
            if self.ema is not None:
                self.ema.load_state_dict(st["ema"])
            self.pos = _Position(st["step"], st["epoch"], st["batch"], st["elapsed_s"], st["samples_total"])
            lg = st["log"]
            self.acc = _Log(sums=lg["sums"], steps=lg["steps"], samples=lg["samples"], nonfinite=lg["nonfinite"])
            _set_rng_state(st["rng"], self.dev)
            self.resumed_from = self.pos.step
        if self.world.main:
            truncate_after(self.log.path, self.pos.step)

    def checkpoint(self) -> None:
        """The trainer state and the (EMA) weights in ``checkpoint/``, and the loss plot (rank 0)."""
        if not self.world.main:
            return
        p = self.pos
        st = {
            "step": p.step,
            "epoch": p.epoch,
            "batch": p.batch,
            "elapsed_s": p.elapsed_s,
            "samples_total": p.samples_total,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "ema": self.ema.state_dict() if self.ema is not None else None,
            "rng": _rng_state(self.dev),
            "log": self.acc.state(),
        }
        buf = io.BytesIO()
        torch.save(st, buf)
        with _weights(self.model, self.ema.shadow if self.ema is not None else None):
            extra = {"step": p.step, "of_steps": self.preset.steps, "task": self.task.name}
            self.model.save_pretrained(self.ckpt_dir, extra=extra)
        atomic_write_bytes(self.state_path, buf.getvalue())
        plot_loss_curves(
            read_metrics(self.log.path), self.out / "loss.png", title=f"{self.task.name} / {self.preset_name}"
        )

    def _batches(self, loader_gen: torch.Generator) -> tuple[list[list[int]], Iterator[dict]]:
        """The epoch's batch list and a loader over its batches from the current one on (this rank's share)."""
        preset, seed, epoch = self.preset, self.preset.seed, self.pos.epoch
        batches = epoch_batches(self.n, preset.batch_size, seed, epoch)
        if hasattr(self.dataset, "set_epoch"):
            self.dataset.set_epoch(epoch)
        loader_gen.manual_seed(derive_seed(seed, "loader", epoch))
        it = iter(
            DataLoader(
                self.dataset,
                batch_sampler=[ddp.rank_share(b, self.world)[1] for b in batches[self.pos.batch :]],
                collate_fn=self.task.collate,
                num_workers=preset.num_workers,
                worker_init_fn=functools.partial(_worker_init, seed, epoch) if preset.num_workers else None,
                generator=loader_gen,  # its own: the loader must not draw from the global generator
                pin_memory=self.dev.type == "cuda",
            )
        )
        return batches, it

    def _step(
        self, batch: dict, positions: list[int], share: list[int]
    ) -> tuple[dict, float, float, bool, float, float]:
        """One optimizer step on ``batch``: the loss terms, its loss weight and the global one (data-parallel), the
        gradient norm, whether a gradient had to be cleaned of NaN / inf, and the learning rate it ran with."""
        task, world, dev, preset, model = self.task, self.world, self.dev, self.preset, self.model
        seed, step = preset.seed, self.pos.step
        batch = {k: v.to(dev, non_blocking=True) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        batch["sample_seeds"] = [derive_seed(seed, "sample", step, j) for j in positions]
        if world.distributed:
            batch["global_sum"] = functools.partial(ddp.all_reduce_sum, device=dev)
            _seed_all(seed, "step", step, "rank", world.rank)
        model.train()
        with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=preset.precision == "bf16"):
            terms = task.loss(model, batch)
        loss = terms.get("loss") if isinstance(terms, dict) else None
        if not isinstance(loss, torch.Tensor) or loss.ndim != 0:
            raise CadGraspError(f"task {task.name}: loss() must return a dict whose 'loss' is a scalar tensor")
        lr = self.optimizer.param_groups[0]["lr"]
        self.optimizer.zero_grad(set_to_none=True)
        weight = weight_total = 0.0
        if world.distributed:
            weight = _loss_weight(terms, getattr(task, "loss_weight", None), len(share), task.name)
            factor, weight_total = ddp.loss_scale(weight, dev, world)
            (loss.float() * factor).backward()
            ddp.all_reduce_gradients(self.params)
        else:
            loss.float().backward()
        bad = False
        for p in self.params:
            if p.grad is not None and not torch.isfinite(p.grad).all():
                p.grad.nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0)
                bad = True
        if preset.grad_clip > 0:
            gnorm = float(torch.nn.utils.clip_grad_norm_(self.params, preset.grad_clip))
        else:
            norms = [p.grad.norm() for p in self.params if p.grad is not None]
            gnorm = float(torch.linalg.vector_norm(torch.stack(norms)))
        self.optimizer.step()
        self.scheduler.step()
        if world.distributed:
            ddp.average_buffers(model, world)
        if self.ema is not None:
            self.ema.update(model)
        return terms, weight, weight_total, bad, gnorm, lr

    def _account(self, values: dict[str, float], gnorm: float, lr: float, bs: int, bad: bool) -> None:
        """Add a step to the running sums; every ``log_every`` steps (and at the last) write their means."""
        acc, preset, pos = self.acc, self.preset, self.pos
        for k, v in values.items():
            acc.sums[k] = acc.sums.get(k, 0.0) + v
        acc.sums["grad_norm"] = acc.sums.get("grad_norm", 0.0) + gnorm
        acc.sums["lr"] = acc.sums.get("lr", 0.0) + lr
        acc.steps += 1
        acc.samples += bs
        acc.nonfinite += int(bad)
        if pos.step % preset.log_every == 0 or pos.step == preset.steps:
            now = time.perf_counter()
            row = {"step": pos.step, "epoch": pos.epoch}
            row["lr"] = acc.sums.pop("lr") / acc.steps
            row |= {k: v / acc.steps for k, v in acc.sums.items()}
            row["nonfinite_grad_steps"] = acc.nonfinite
            row["samples_per_s"] = acc.samples / max(now - acc.t0, 1e-9)
            row["elapsed_s"] = pos.elapsed_s
            if self.world.main:
                self.log.append(row)
            self.acc = _Log(sums={}, t0=now)

    def loop(self, progress: Progress | None) -> None:
        """Steps until the preset's last, checkpointing every ``checkpoint_every``; Ctrl-C checkpoints and raises
        ``TrainingInterrupted`` (every rank at the step where they agreed to stop)."""
        preset, world, pos = self.preset, self.world, self.pos
        loader_gen = torch.Generator()
        it, batches = None, []
        last_ckpt = pos.step if self.resumed_from is not None else -1
        self.first_loss = None
        self.t_run = time.perf_counter()
        stop = False
        with _stop_on_sigint() as flag:
            self.acc.t0 = time.perf_counter()
            # One process stops as soon as Ctrl-C comes; ranks stop together, at the step where they agreed to.
            while pos.step < preset.steps and not stop and not (flag["stop"] and not world.distributed):
                t_step = time.perf_counter()
                if it is None:
                    batches, it = self._batches(loader_gen)
                try:
                    batch = next(it)
                except RuntimeError:
                    if flag["stop"]:  # a worker hit by the same Ctrl-C
                        break
                    raise
                bs = len(batches[pos.batch])
                positions, share = ddp.rank_share(batches[pos.batch], world)
                terms, weight, weight_total, bad, gnorm, lr = self._step(batch, positions, share)
                pos.step += 1
                pos.samples_total += bs
                pos.batch += 1
                if pos.batch >= len(batches):
                    pos.epoch, pos.batch, it = pos.epoch + 1, 0, None
                # Scalars only: a task may return tensors for its own use; they are not logged.
                values = {
                    k: float(v.detach().float()) if isinstance(v, torch.Tensor) else float(v)
                    for k, v in terms.items()
                    if (isinstance(v, torch.Tensor) and v.numel() == 1) or isinstance(v, int | float)
                }
                if world.distributed:
                    key = getattr(self.task, "loss_weight", None)
                    values, stop = _reduce_terms(values, weight, weight_total, key, flag["stop"], self.dev, world)
                else:
                    stop = flag["stop"]
                if self.first_loss is None:
                    self.first_loss = values["loss"]
                pos.elapsed_s += time.perf_counter() - t_step
                self._account(values, gnorm, lr, bs, bad)
                if progress is not None:
                    progress(pos.step, preset.steps, f"loss {values['loss']:.4g} lr {lr:.2e}")
                if pos.step % preset.checkpoint_every == 0 or pos.step == preset.steps:
                    self.checkpoint()
                    last_ckpt = pos.step
            if (stop or flag["stop"]) and pos.step < preset.steps:
                if last_ckpt != pos.step:
                    self.checkpoint()
                ddp.barrier(world)
                raise TrainingInterrupted(pos.step, preset.steps, self.ckpt_dir)

    def finish(self) -> dict[str, Any]:
        """The final (EMA) weights with their training record in the run folder, the loss plot, and the summary."""
        from cadgrasp.data.jobs import code_version

        wall = time.perf_counter() - self.t_run
        world, preset, pos, task, out = self.world, self.preset, self.pos, self.task, self.out
        ddp.barrier(world)  # rank 0 has written every metrics line
        rows = read_metrics(self.log.path)
        elapsed = pos.elapsed_s
        summary = {
            "task": task.name,
            "preset": self.preset_name,
            "out": str(out),
            "model": str(out / "model.safetensors"),
            "metrics": str(self.log.path),
            "loss_png": str(out / "loss.png"),
            "steps": preset.steps,
            "steps_this_run": preset.steps - (self.resumed_from or 0),
            "resumed_from": self.resumed_from,
            "wall_s": elapsed,
            "wall_s_this_run": wall,
            "samples_per_s": pos.samples_total / elapsed if elapsed > 0 else None,
            "batch_size": preset.batch_size,
            "world_size": world.size,
            "device": str(self.dev),
            "first_loss": rows[0].get("loss") if rows else self.first_loss,
            "final_loss": rows[-1].get("loss") if rows else None,
            "dataset_items": self.n,
        }
        scenes_used = dataset_scenes(self.dataset)
        extra = {
            "task": task.name,
            "preset": self.preset_name,
            "steps": preset.steps,
            "wall_s": elapsed,
            "samples_per_s": summary["samples_per_s"],
            "device": str(self.dev),
            "world_size": world.size,
            "data_dir": str(self.data_dir),
            "dataset_items": self.n,
            "dataset_scenes": scenes_used,
            "final_loss": summary["final_loss"],
            "train": config_to_dict(preset),
            "data": config_to_dict(self.data_cfg),
            "settings_sha256": self.sha,
            "cadgrasp_version": code_version(),
        }
        if self.init_record is not None:
            extra["init"] = self.init_record
        if world.main:
            with _weights(self.model, self.ema.shadow if self.ema is not None else None):
                self.model.save_pretrained(out, extra=extra)
                finalize = getattr(task, "finalize", None)
                if finalize is not None:  # e.g. the joint scene_wrist task exports its two halves
                    finalize(self.model, out, extra)
            plot_loss_curves(rows, out / "loss.png", title=f"{task.name} / {self.preset_name}")
        ddp.barrier(world)  # every rank returns with the run folder complete
        summary["dataset_scenes"] = len(scenes_used) if scenes_used is not None else None
        return summary


def _loss_weight(terms: dict[str, Any], key: str | None, samples: int, task_name: str) -> float:
    """What this rank's loss is a mean over: the task's ``loss_weight`` term, or else its sample count."""
    if key is None:
        return float(samples)
    v = terms.get(key)
    if v is None:
        raise CadGraspError(f"task {task_name}: loss_weight names the term {key!r}, which loss() did not return")
    w = float(v.detach()) if isinstance(v, torch.Tensor) else float(v)
    if not (w >= 0 and math.isfinite(w)):
        raise CadGraspError(f"task {task_name}: the loss weight {key!r} is {w}; it must be a count >= 0")
    return w


def _reduce_terms(
    values: dict[str, float],
    weight: float,
    weight_total: float,
    weight_key: str | None,
    stop: bool,
    dev: torch.device,
    world: ddp.World,
) -> tuple[dict[str, float], bool]:
    """The global batch's logged terms (weighted means over the ranks; the weight term summed) and whether
    any rank was asked to stop, in one all_reduce."""
    keys = sorted(values)
    w = weight if weight_total > 0 else 1.0
    total = weight_total if weight_total > 0 else float(world.size)
    vec = [values[k] if k == weight_key else w * values[k] for k in keys] + [float(len(keys)), float(stop)]
    red = ddp.all_reduce_sum(vec, dev)
    if red[-2] != len(keys) * world.size:
        raise CadGraspError(
            "the ranks' loss() returned different terms; a task must return the same keys on every batch"
        )
    out = {k: red[i] if k == weight_key else red[i] / total for i, k in enumerate(keys)}
    return {k: out[k] for k in values}, red[-1] > 0


def init_source(init: str | Path) -> dict[str, Any]:
    """The record of a run's ``init`` weights (its folder, kind and weights checksum), read from config.json."""
    folder = model_folder(init)
    meta = read_model_config(folder)
    return {"path": str(folder.resolve()), "kind": meta.get("kind"), "sha256": meta.get("sha256")}


def load_init_weights(model: PretrainedModel, init: str | Path) -> None:
    """Copy the weights of the model folder ``init`` into ``model`` (same kind, same tensor names and shapes, after
    ``model.adapt_init_state``: e.g. an IBS model gaining the hand prior)."""
    src = PretrainedModel.from_pretrained(init)
    if type(src) is not type(model):
        raise ConfigError(
            "train",
            "init",
            str(init),
            f"holds a {src.kind} model, the task trains a {model.kind}; pass a {model.kind} folder",
        )
    try:
        model.load_state_dict(model.adapt_init_state(src.state_dict()))
    except RuntimeError as exc:
        first = str(exc).splitlines()[1:2] or [str(exc)]
        raise ConfigError(
            "train",
            "init",
            str(init),
            f"its weights do not fit this preset's model ({first[0].strip()}); "
            "train with the preset (and overrides) that model was made with, or drop --init",
        ) from None
