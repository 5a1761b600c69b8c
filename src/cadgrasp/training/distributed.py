"""Data-parallel training under ``torchrun``: the process group, each rank's share and the reductions.

    torchrun --nproc_per_node 2 -m cadgrasp train wrist DATA --preset ci --out RUN

torchrun starts one process per rank and sets ``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK``;
:func:`init_world` reads them and joins the process group: gloo on CPU, NCCL on CUDA (rank r on
``cuda:LOCAL_RANK``). Without them (a plain ``cadgrasp train``) the world is one process and nothing here
communicates, so a one-process run is exactly what it was before torchrun support.

**The rule.** The global batch is the preset's ``batch_size`` whatever the world size W: the trainer cuts
the same epoch order into the same global batches, and rank r trains on positions ``r, r + W, r + 2W, ...``
of each (:func:`rank_share`), so ``batch_size`` must be a multiple of W. After each rank's backward the
gradients are summed over the ranks (one ``all_reduce`` of one flat buffer); each rank's loss was first
scaled by its share of the global loss weight (:func:`loss_scale`), so the sum is the gradient of the
global batch's loss, up to the order of float additions.

**Why not DistributedDataParallel.** DDP synchronises gradients only for a model's ``forward``; the
tasks train through other methods (``model.loss`` of the diffusion models, ``velocity``, ``encode``), and a
task's loss may be a mean over a count that differs between ranks (the wrist task's valid grasps), which
DDP's plain average gets wrong. One explicit reduction after backward covers every task and every method.
Because every rank then holds the same summed gradient, AdamW, the schedule and the EMA step identically
on every rank: parameters and EMA stay equal without being broadcast again, and rank 0 saves them.

Floating buffers (BatchNorm's running statistics) are averaged over the ranks after each step, so ranks
stay equal. BatchNorm's *batch* statistics would be over each rank's share; a task that sets
``sync_batchnorm = True`` (the scene task) has its model's BatchNorm layers replaced by
:class:`SyncBatchNorm` under torchrun, which normalises over the whole global batch (torch's own
``nn.SyncBatchNorm`` runs on GPUs only; this one runs on gloo and NCCL alike). It all-reduces in every
forward, so only a task whose ranks run the same forwards in the same order may set it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from jaxtyping import Float
from torch import Tensor, nn
from torch.nn.modules.batchnorm import _BatchNorm

from cadgrasp.errors import CadGraspError, InputError

ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK")
"""The environment torchrun sets for each process it starts."""


@dataclass(frozen=True)
class World:
    """This process's place among the ranks of a data-parallel run (one process: rank 0 of 1)."""

    rank: int = 0
    """Global rank, 0 .. size - 1 (rank 0 writes the run folder and prints)."""
    size: int = 1
    """World size W: processes that share each global batch."""
    local_rank: int = 0
    """Rank on this node: the CUDA device index under NCCL."""
    owns_group: bool = False
    """True when :func:`init_world` created the process group (and :func:`close_world` destroys it)."""

    def __post_init__(self) -> None:
        if not (0 <= self.rank < self.size) or self.local_rank < 0:
            raise InputError(
                f"torchrun environment: RANK={self.rank}, WORLD_SIZE={self.size}, LOCAL_RANK={self.local_rank} "
                "is not a valid rank; start the run with torchrun (or unset these variables)"
            )

    @property
    def main(self) -> bool:
        """True on the rank that writes checkpoints, metrics and prints progress."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.size > 1


def detect_world(environ: dict[str, str] | None = None) -> World:
    """The world torchrun's environment describes (no variables, or WORLD_SIZE=1: one process)."""
    env = os.environ if environ is None else environ
    if "WORLD_SIZE" not in env:
        return World()
    values = {}
    for name in ENV:
        raw = env.get(name, "0")
        try:
            values[name] = int(raw)
        except ValueError:
            raise InputError(
                f"torchrun environment: {name}={raw!r} is not an integer; start the run with torchrun"
            ) from None
    return World(values["RANK"], values["WORLD_SIZE"], values["LOCAL_RANK"])


def init_world(device: str | torch.device) -> tuple[World, torch.device]:
    """Join the process group torchrun's environment names; returns the world and this rank's device.

    CPU ranks use gloo. CUDA ranks use NCCL on ``cuda:LOCAL_RANK`` (``--device cuda``; an explicit other
    index is refused, since torchrun already gives each process its GPU). One process: no group, the device
    as given."""
    world = detect_world()
    dev = torch.device(device)
    if not world.distributed:
        return world, dev
    if dev.type == "cuda":
        if dev.index is not None and dev.index != world.local_rank:
            raise InputError(
                f"--device {device} under torchrun: each rank trains on cuda:LOCAL_RANK "
                f"(here cuda:{world.local_rank}); pass --device cuda"
            )
        if torch.cuda.device_count() <= world.local_rank:
            raise CadGraspError(
                f"rank {world.rank}: LOCAL_RANK {world.local_rank} but torch sees {torch.cuda.device_count()} CUDA "
                "device(s); start at most that many processes per node (--nproc_per_node)"
            )
        dev = torch.device("cuda", world.local_rank)
        torch.cuda.set_device(dev)
        backend = "nccl"
    elif dev.type == "cpu":
        backend = "gloo"
    else:
        raise InputError(f"--device {device}: torchrun training runs on cpu (gloo) or cuda (NCCL)")
    if dist.is_initialized():  # the caller made the group (a test, a notebook): use it as it is
        if dist.get_world_size() != world.size or dist.get_rank() != world.rank:
            raise CadGraspError(
                f"a process group of {dist.get_world_size()} ranks exists but the environment says {world.size}"
            )
        return world, dev
    dist.init_process_group(backend)
    return World(world.rank, world.size, world.local_rank, owns_group=True), dev


def close_world(world: World) -> None:
    """Leave the process group if :func:`init_world` made it."""
    if world.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def rank_share(batch: list[int], world: World) -> tuple[list[int], list[int]]:
    """(positions, sample indices) of this rank's share of a global batch: positions r, r + W, ... of it."""
    positions = list(range(world.rank, len(batch), world.size))
    return positions, [batch[p] for p in positions]


def check_batch_splits(global_batch: int, world: World, what: str) -> None:
    """Refuse a global batch that W ranks cannot share equally (the error names the fix)."""
    if global_batch % world.size:
        raise InputError(
            f"{what} is {global_batch} samples, which {world.size} processes cannot share equally: the global "
            f"batch is fixed (independent of the world size), so start a number of processes that divides it "
            f"(--nproc_per_node, --nproc) or change the batch (train.batch_size)"
        )


def _device_of(params: list[torch.Tensor]) -> torch.device:
    return params[0].device if params else torch.device("cpu")


def all_reduce_sum(values: list[float], device: torch.device) -> list[float]:
    """Elementwise sum of ``values`` over the ranks (float64, so counts stay exact)."""
    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t.tolist()


def loss_scale(weight: float, device: torch.device, world: World) -> tuple[float, float]:
    """(this rank's loss factor, global weight). The global loss is ``sum_r w_r loss_r / sum_r w_r``; a rank
    scales its loss by ``w_r / sum_r w_r`` so the summed gradients are that loss's. All weights 0 (no rank
    has anything to average): equal factors 1 / W."""
    (total,) = all_reduce_sum([weight], device)
    if total <= 0:
        return 1.0 / world.size, 0.0
    return weight / total, total


def all_reduce_gradients(params: list[torch.nn.Parameter]) -> None:
    """Sum every parameter's gradient over the ranks, in one flat buffer (None counts as zero; a gradient
    that is None on every rank stays None, so AdamW skips that parameter exactly as in one process)."""
    if not params:
        return
    dev = _device_of(params)
    has = torch.tensor([p.grad is not None for p in params], dtype=torch.float32, device=dev)
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch.cat([g.reshape(-1).float() for g in grads] + [has])
    dist.all_reduce(flat, op=dist.ReduceOp.SUM)
    n_any = flat[-len(params) :]
    i = 0
    for p, k in zip(params, n_any.tolist(), strict=True):
        size = p.numel()
        if k > 0:
            g = flat[i : i + size].view_as(p).to(p.dtype)
            if p.grad is None:
                p.grad = g.clone()
            else:
                p.grad.copy_(g)
        i += size


@torch.no_grad()
def average_buffers(model: torch.nn.Module, world: World) -> None:
    """Average the floating buffers (BatchNorm running mean / var) over the ranks; integer ones (counters)
    are equal on every rank already."""
    bufs = [b for b in model.buffers() if b.is_floating_point()]
    if not bufs:
        return
    flat = torch.cat([b.reshape(-1).double() for b in bufs])
    dist.all_reduce(flat, op=dist.ReduceOp.SUM)
    flat /= world.size
    i = 0
    for b in bufs:
        b.copy_(flat[i : i + b.numel()].view_as(b).to(b.dtype))
        i += b.numel()


@torch.no_grad()
def broadcast_module(model: torch.nn.Module) -> None:
    """Rank 0's parameters and buffers on every rank (a seeded init already agrees; this makes it certain)."""
    for t in list(model.parameters()) + list(model.buffers()):
        dist.broadcast(t.data, src=0)


def barrier(world: World) -> None:
    if world.distributed:
        dist.barrier()


class _AllReduceSum(torch.autograd.Function):
    """Sum over the ranks with autograd: y = sum_r x_r, so each rank's gradient is the sum of the ranks' output
    gradients (the summed per-rank losses are the global loss)."""

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:  # noqa: ANN001
        y = x.clone()
        dist.all_reduce(y, op=dist.ReduceOp.SUM)
        return y

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:  # noqa: ANN001
        g = grad.clone()
        dist.all_reduce(g, op=dist.ReduceOp.SUM)
        return g


class SyncBatchNorm(_BatchNorm):
    """BatchNorm whose training-mode statistics are over every rank's batch (the global batch), with autograd
    through the reductions, so the summed gradients are those of one process normalising the whole batch.

    Same parameters and buffers as the BatchNorm it replaces (the state dict is unchanged). Eval mode, or no
    process group: plain BatchNorm. Statistics in float32 (two passes: the mean, then the squared deviations,
    as a one-process BatchNorm); the running variance is unbiased over the global count."""

    def _check_input_dim(self, x: Tensor) -> None:
        if x.dim() < 2:
            raise CadGraspError(f"SyncBatchNorm: input of shape {tuple(x.shape)}; it needs (N, C, ...)")

    def forward(self, x: Float[Tensor, "N C *rest"]) -> Float[Tensor, "N C *rest"]:
        if not self.training or not (dist.is_available() and dist.is_initialized()):
            return super().forward(x)
        self._check_input_dim(x)
        dims = [0, *range(2, x.dim())]
        shape = (1, -1) + (1,) * (x.dim() - 2)
        xf = x.float()
        count = torch.full((1,), float(xf.numel() // xf.shape[1]), device=x.device)
        s = _AllReduceSum.apply(torch.cat([xf.sum(dims), count]))
        n = s[-1].detach()
        if float(n) < 2:
            raise CadGraspError("SyncBatchNorm: the global batch holds one value per channel; batch more samples")
        mean = s[:-1] / n
        dev = xf - mean.view(shape)
        var = _AllReduceSum.apply(dev.square().sum(dims)) / n
        y = dev * torch.rsqrt(var + self.eps).view(shape)
        if self.affine:
            y = y * self.weight.view(shape) + self.bias.view(shape)
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked.add_(1)
                f = 1.0 / float(self.num_batches_tracked) if self.momentum is None else self.momentum
                self.running_mean.mul_(1 - f).add_(f * mean.detach().to(self.running_mean))
                self.running_var.mul_(1 - f).add_(f * (var.detach() * n / (n - 1)).to(self.running_var))
        return y.to(x.dtype)


def convert_sync_batchnorm(model: nn.Module) -> int:
    """Replace every BatchNorm layer of ``model`` by a :class:`SyncBatchNorm` holding its parameters and
    buffers (in place); returns how many were replaced."""
    replaced = 0
    for name, child in list(model.named_children()):
        if isinstance(child, _BatchNorm) and not isinstance(child, SyncBatchNorm):
            sync = SyncBatchNorm(child.num_features, child.eps, child.momentum, child.affine, child.track_running_stats)
            sync.load_state_dict(child.state_dict())
            sync.train(child.training)
            sync.to(next(child.buffers(), torch.empty(0)).device)
            setattr(model, name, sync)
            replaced += 1
        else:
            replaced += convert_sync_batchnorm(child)
    return replaced
