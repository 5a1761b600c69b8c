"""Data-parallel training (torchrun, gloo on CPU): 2 processes train as 1, and a run resumes on another world size.

The tasks train on their ``ci`` presets with a global batch of 2 (so each of 2 ranks trains one sample a step)
on the bundled box scene rendered twice: ``wrist``; ``ibs`` (batch 2 items of 2 IBS, dropout on: per-item
noise, coin and dropout masks, contact terms over the global batch's voxels); ``scene`` with GroupNorm
(``model.norm=group``: per-sample normalisation); ``scene`` with its default BatchNorm, synchronised over the
ranks (``SyncBatchNorm``; tolerance ``BN_RTOL`` / ``BN_ATOL``). Tolerance: logged terms and final weights agree
with the one-process run to ``RTOL`` / ``ATOL`` (measured: wrist 2.5e-8 relative on the losses, ibs 7.2e-8 and
bit-identical weights); the only difference allowed is the order of the float additions (two half-batch
gradients summed instead of one batch's).
"""

import json
import multiprocessing
import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
from safetensors.torch import load_file

from cadgrasp.errors import InputError
from cadgrasp.seeds import derive_seed
from cadgrasp.threads import torch_threads
from cadgrasp.training import TrainingInterrupted
from cadgrasp.training.distributed import World, check_batch_splits, detect_world, rank_share
from cadgrasp.training.metrics_log import read_metrics
from cadgrasp.training.trainer import train
from cadgrasp.training.wrist_task import WristTask

pytestmark = pytest.mark.skipif(not dist.is_available() or not dist.is_gloo_available(), reason="no gloo backend")

RTOL, ATOL = 1e-5, 1e-6
"""What "the same as one process" means here (float reduction order only)."""
TIME_FIELDS = {"samples_per_s", "elapsed_s"}
TIMEOUT_S = 240


@pytest.fixture(scope="module")
def one_process(box_root, tmp_path_factory):
    """The reference: the same run in this one process."""
    out = tmp_path_factory.mktemp("ddp_ref") / "run"
    train_one_thread(WristTask(), box_root, "ci", out)
    return out


def train_one_thread(*args, **kwargs):
    """``train`` in this process with one torch thread, as each spawned rank runs: another thread count sums the
    convolutions in another order, and AdamW turns that rounding into weight differences above ATOL (seen in CI
    with 2 threads: 3.6e-6 on one IBS weight)."""
    with torch_threads(1):
        return train(*args, **kwargs)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rows(run: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIME_FIELDS} for r in read_metrics(run / "metrics.jsonl")]


def _assert_same_run(run: Path, ref: Path, steps: tuple[int, ...] = (2, 4, 6)) -> None:
    rows, ref_rows = _rows(run), _rows(ref)
    assert [r["step"] for r in rows] == [r["step"] for r in ref_rows] == list(steps)
    for r, e in zip(rows, ref_rows, strict=True):
        assert list(r) == list(e)
        for k in e:
            assert r[k] == pytest.approx(e[k], rel=RTOL, abs=ATOL), (r["step"], k)
    w, w_ref = load_file(run / "model.safetensors"), load_file(ref / "model.safetensors")
    assert w.keys() == w_ref.keys()
    for k in w_ref:
        torch.testing.assert_close(w[k], w_ref[k], rtol=RTOL, atol=ATOL)


def _torchrun(box_root: Path, run: Path, *flags: str) -> dict:
    """``torchrun --nproc_per_node 2 -m cadgrasp train wrist DATA --preset ci --out RUN --json FLAGS`` on loopback."""
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1"]
    cmd += ["--master_port", str(_free_port()), "-m", "cadgrasp", "train", "wrist", str(box_root), "--preset", "ci"]
    cmd += ["--out", str(run), "--json", *flags]
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    p = subprocess.run(cmd, env=env | {"OMP_NUM_THREADS": "1"}, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout)  # one JSON document: rank 0 alone reports


class _StopAt(WristTask):
    """The wrist task, with Ctrl-C in its ``stop_call``-th loss (as a user would press it). ``uneven``: views
    whose sample seed is a multiple of 3 lose 5 of their valid grasps, so the ranks' losses are means over different
    counts (the trainer must weight them by ``valid_grasps``, not average them)."""

    def __init__(self, stop_call: int = -1, uneven: bool = False) -> None:
        super().__init__()
        self.stop_call, self.uneven, self.calls = stop_call, uneven, 0

    def loss(self, model, batch):
        self.calls += 1
        if self.calls == self.stop_call:
            os.kill(os.getpid(), signal.SIGINT)
        if self.uneven:
            for b, seed in enumerate(batch["sample_seeds"]):
                if seed % 3 == 0:
                    batch["grasp_valid"][b, :5] = False
        return super().loss(model, batch)


@pytest.mark.slow
def test_torchrun_two_processes_continue_a_one_process_run(box_root, one_process, tmp_path):
    """1 process for 2 steps (Ctrl-C), then ``torchrun`` 2 processes ``--resume`` to the end: the same log
    and weights as the uninterrupted one-process run (steps 3-6 come from the 2-process half)."""
    run = tmp_path / "run"
    with pytest.raises(TrainingInterrupted):
        train_one_thread(_StopAt(2), box_root, "ci", run)
    assert [r["step"] for r in read_metrics(run / "metrics.jsonl")] == [2]
    summary = _torchrun(box_root, run, "--resume")
    assert summary["world_size"] == 2 and summary["resumed_from"] == 2 and summary["steps"] == 6
    assert json.loads((run / "run.json").read_text())["world_size"] == 2
    assert len(read_metrics(run / "metrics.jsonl")) == 3  # rank 0 alone writes the log
    _assert_same_run(run, one_process)


@pytest.mark.long
def test_torchrun_two_processes_train_as_one(box_root, one_process, tmp_path):
    run = tmp_path / "run2"
    summary = _torchrun(box_root, run)
    assert summary["world_size"] == 2 and summary["batch_size"] == 2 and summary["resumed_from"] is None
    assert (run / "loss.png").is_file() and (run / "checkpoint" / "trainer_state.pt").is_file()
    _assert_same_run(run, one_process)


def _become_rank(rank: int, world: int, port: int) -> None:
    """This spawned process as rank ``rank`` of ``world`` on loopback ``port``, one torch thread."""
    os.environ |= {"MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "OMP_NUM_THREADS": "1"}
    os.environ |= {"RANK": str(rank), "WORLD_SIZE": str(world), "LOCAL_RANK": str(rank)}
    torch.set_num_threads(1)


def _rank_main(rank: int, world: int, port: int, data: str, out: str, stop_rank: int, stop_call: int) -> None:
    """One rank of a spawned 2-process run of the wrist ci preset; ``stop_rank`` gets Ctrl-C in its
    ``stop_call``-th loss (the ranks must then agree to stop after that step and checkpoint)."""
    _become_rank(rank, world, port)
    try:
        train(_StopAt(stop_call if rank == stop_rank else -1, uneven=True), data, "ci", out)
    except TrainingInterrupted as exc:
        Path(out, f"stopped_{rank}.json").write_text(json.dumps({"step": exc.step}))


@pytest.mark.long
def test_two_processes_stop_together_and_resume_on_one(box_root, tmp_path):
    """Ctrl-C on rank 1 only: both ranks stop after step 2 and rank 0 checkpoints; one process resumes it.
    The views have unequal valid-grasp counts (``_StopAt.uneven``), so the ranks' losses must be weighted."""
    ref = tmp_path / "ref"
    train_one_thread(_StopAt(uneven=True), box_root, "ci", ref)
    # the premise: on steps of both halves exactly one of the two views (one per rank) loses grasps
    uneven = [sum(derive_seed(0, "sample", step, j) % 3 == 0 for j in range(2)) == 1 for step in range(6)]
    assert any(uneven[:2]) and any(uneven[2:])
    run = tmp_path / "run"
    _run_two_ranks(_rank_main, (str(box_root), str(run), 1, 2))
    assert [json.loads((run / f"stopped_{r}.json").read_text())["step"] for r in range(2)] == [2, 2]
    assert [r["step"] for r in read_metrics(run / "metrics.jsonl")] == [2]
    for r in range(2):
        (run / f"stopped_{r}.json").unlink()
    summary = train(_StopAt(uneven=True), box_root, "ci", run, resume=True)  # world size 1 now
    assert summary["resumed_from"] == 2 and summary["world_size"] == 1
    _assert_same_run(run, ref)


def test_world_from_the_environment_and_the_share_rule():
    assert detect_world({}) == World()
    w = detect_world({"RANK": "1", "WORLD_SIZE": "3", "LOCAL_RANK": "1"})
    assert (w.rank, w.size, w.local_rank, w.main, w.distributed) == (1, 3, 1, False, True)
    assert rank_share([10, 11, 12, 13, 14, 15], w) == ([1, 4], [11, 14])
    with pytest.raises(InputError, match="not a valid rank"):
        detect_world({"RANK": "3", "WORLD_SIZE": "3", "LOCAL_RANK": "0"})
    with pytest.raises(InputError, match="not an integer"):
        detect_world({"RANK": "x", "WORLD_SIZE": "2", "LOCAL_RANK": "0"})
    check_batch_splits(4, World(0, 2), "the global batch")
    with pytest.raises(InputError, match="cannot share equally.*nproc_per_node"):
        check_batch_splits(2, World(0, 3), "the global batch")


def test_nproc_builds_the_torchrun_command(box_root, tmp_path, capsys):
    from cadgrasp.cli.main import build_parser, main
    from cadgrasp.cli.train import torchrun_command

    # a batch that 3 processes cannot share is refused before any process starts
    assert main(["train", "wrist", str(box_root), "--preset", "ci", "--out", str(tmp_path / "r"), "--nproc", "3"]) == 2
    assert "preset ci (2) is 2 samples, which 3 processes cannot share" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()

    args = build_parser(["train"]).parse_args(["train", "wrist", "D", "--preset", "ci", "--out", "R", "--nproc", "3"])
    cmd = torchrun_command(args)
    assert cmd[:5] == [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=3"]
    assert cmd[5:] == ["-m", "cadgrasp", "train", "wrist", "D", "--preset", "ci", "--out", "R", "--device", "cpu"]


# ---------------------------------------------------------------- ibs and scene tasks, spawned ranks


def _rank_train(rank: int, world: int, port: int, task: str, data: str, out: str, overrides: dict) -> None:
    """One rank of a spawned run of ``task``'s ci preset with ``overrides``."""
    from cadgrasp.training import get_task

    _become_rank(rank, world, port)
    train(get_task(task), data, "ci", out, overrides=overrides)


def _spawn_two(task: str, data: Path, out: Path, overrides: dict) -> None:
    _run_two_ranks(_rank_train, (task, str(data), str(out), overrides))


def _run_two_ranks(target, args: tuple) -> None:
    """``target(rank, 2, port, *args)`` in 2 spawned processes on a free loopback port; both must exit 0."""
    port, ctx = _free_port(), multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=target, args=(r, 2, port, *args), daemon=True) for r in range(2)]
    for p in procs:
        p.start()
    try:
        for p in procs:
            p.join(TIMEOUT_S)
    finally:
        for p in procs:
            if p.is_alive():
                p.kill()
    assert [p.exitcode for p in procs] == [0, 0]


IBS_OVERRIDES = {"train.batch_size": 2, "train.steps": 2, "train.seed": 5}
"""The ibs ci preset (dropout 0.1, self-conditioning 0.5) with 2 items a step, one per rank; seed 5: on both
steps one item draws a self-conditioning pass and the other not (``_coins``)."""


def _coins(seed: int, steps: int, shape: tuple[int, ...]) -> list[list[bool]]:
    """Each item's self-conditioning coin (p 0.5) per step, as ``IBSDiffusion.loss_sums`` draws it from the
    item's sample seed: after the times (B) and the noise (shape of its IBS targets)."""
    out = []
    for step in range(steps):
        row = []
        for j in range(2):
            g = torch.Generator().manual_seed(derive_seed(seed, "sample", step, j))
            torch.rand(shape[0], generator=g)
            torch.randn(shape, generator=g)
            row.append(torch.rand((), generator=g).item() < 0.5)
        out.append(row)
    return out


SCENE_OVERRIDES = {"model.norm": "group", "model.groups": 4, "train.steps": 4}
"""The scene ci preset (width 4, batch 2) with per-sample GroupNorm."""


@pytest.fixture(scope="module")
def ibs_root(box_root, tmp_path_factory):
    """``box_root`` with IBS labels for both views."""
    from cadgrasp.data.ibs_labels import IBSDatasetConfig, compute_dataset_ibs
    from cadgrasp.threads import torch_threads

    r = tmp_path_factory.mktemp("ddp_ibs") / "data"
    shutil.copytree(box_root, r)
    with torch_threads(1):
        compute_dataset_ibs(r, IBSDatasetConfig(views="all"))
    return r


def test_ibs_loss_of_two_shares_is_the_loss_of_the_batch():
    """In one process, the IBS task's loss of a 2-item batch and the loss-weighted sum of its two one-item
    shares (each told the global voxel counts, as ``global_sum`` does) give the same gradient; the per-item
    draws (noise, coin, dropout) do not depend on torch's global generator or on the item's batch-mates."""
    from cadgrasp.models.ibs_diffusion import IBSDiffusion, IBSDiffusionConfig, ibs_loss_sums
    from cadgrasp.training.ibs_task import TASK as IBS

    torch.manual_seed(0)
    model = IBSDiffusion(IBSDiffusionConfig(resolution=8, base_channels=4, dropout=0.3, self_condition_prob=0.5))
    g = torch.Generator().manual_seed(1)
    target = torch.where(torch.rand(4, 2, 8, 8, 8, generator=g) < 0.3, 1.0, -1.0)
    target[:, 1] += (torch.rand(4, 8, 8, 8, generator=g) < 0.2).float() * (1 + target[:, 1].gt(0).float())
    assert (target[:2, 1] > 1.5).sum() != (target[2:, 1] > 1.5).sum()  # shares of unequal thumb counts
    cond = (torch.rand(4, 1, 8, 8, 8, generator=g) < 0.2).float()
    seeds = [derive_seed(0, "sample", 0, j) for j in range(2)]  # 2 items of 2 IBS
    assert _coins(0, 1, (2, 2, 8, 8, 8)) == [[True, False]]  # one item self-conditions, the other not

    def grads(out: dict, factor: float = 1.0) -> list[torch.Tensor]:
        model.zero_grad()
        (out["loss"] * factor).backward()
        return [p.grad.clone() for p in model.parameters()]

    whole = IBS.loss(model, {"target": target, "condition": cond, "sample_seeds": seeds})
    g_whole = grads(whole)
    torch.manual_seed(123)  # another global stream: the same draws
    again = IBS.loss(model, {"target": target, "condition": cond, "sample_seeds": seeds})
    assert again["loss"] == whole["loss"]
    _, counts = ibs_loss_sums(target, target)
    totals = [4.0, *counts.tolist()]
    g_sum, logged = None, 0.0
    for r in range(2):
        share = {"target": target[2 * r : 2 * r + 2], "condition": cond[2 * r : 2 * r + 2]}
        out = IBS.loss(model, share | {"sample_seeds": seeds[r : r + 1], "global_sum": lambda v: totals})
        assert out["ibs"] == 2
        gr = grads(out, 2 / 4)  # the trainer's loss_scale: this rank's ibs over the global ibs
        g_sum = gr if g_sum is None else [a + b for a, b in zip(g_sum, gr, strict=True)]
        logged += out["loss"].item() * 2 / 4
    assert logged == pytest.approx(whole["loss"].item(), rel=1e-6)
    for a, b in zip(g_sum, g_whole, strict=True):
        torch.testing.assert_close(a, b, rtol=RTOL, atol=ATOL)


@pytest.mark.slow
def test_ibs_two_processes_train_as_one(ibs_root, tmp_path):
    """The ibs ci preset, 2 items a step, dropout on: 2 spawned ranks log the terms and end with the weights of
    the one-process run."""
    from cadgrasp.training.ibs_task import TASK as IBS

    assert _coins(5, 2, (2, 2, 40, 40, 40)) == [[False, True], [True, False]]
    ref = tmp_path / "ref"
    train_one_thread(IBS, ibs_root, "ci", ref, overrides=IBS_OVERRIDES)
    _spawn_two("ibs", ibs_root, tmp_path / "run", IBS_OVERRIDES)
    _assert_same_run(tmp_path / "run", ref, (2,))


@pytest.mark.long
def test_scene_with_group_norm_two_processes_train_as_one(box_root, tmp_path):
    """GroupNorm normalises each view alone: the sharing rule alone makes 2 ranks train as one (measured: terms
    within 1.8e-7 relative, weights within 5.6e-8)."""
    from cadgrasp.training.scene_task import TASK as SCENE

    ref = tmp_path / "ref"
    train_one_thread(SCENE, box_root, "ci", ref, overrides=SCENE_OVERRIDES)
    _spawn_two("scene", box_root, tmp_path / "run", SCENE_OVERRIDES)
    _assert_same_run(tmp_path / "run", ref, (2, 4))


BN_RTOL, BN_ATOL = 1e-4, 1e-5
"""Scene network with BatchNorm: the 1-process run uses torch's BatchNorm, the ranks ``SyncBatchNorm`` (another
summation order of the statistics and their gradients). Measured after 4 steps: terms within 4.5e-6 relative,
weights within 4.3e-6; per-rank BatchNorm statistics (no sync) are off by 8 % and 1.4e-2."""


@pytest.mark.slow
def test_scene_with_batch_norm_two_processes_train_as_one(box_root, tmp_path):
    """The scene task's default BatchNorm, synchronised over the ranks: 2 ranks of one view each train as one
    process normalising both views."""
    from cadgrasp.training.scene_task import TASK as SCENE

    ref, run = tmp_path / "ref", tmp_path / "run"
    train_one_thread(SCENE, box_root, "ci", ref, overrides={"train.steps": 4})
    _spawn_two("scene", box_root, run, {"train.steps": 4})
    rows, ref_rows = _rows(run), _rows(ref)
    assert [r["step"] for r in rows] == [r["step"] for r in ref_rows] == [2, 4]
    for r, e in zip(rows, ref_rows, strict=True):
        assert list(r) == list(e)
        for k in e:
            assert r[k] == pytest.approx(e[k], rel=BN_RTOL, abs=BN_ATOL), (r["step"], k)
    w, w_ref = load_file(run / "model.safetensors"), load_file(ref / "model.safetensors")
    assert w.keys() == w_ref.keys()  # SyncBatchNorm keeps BatchNorm's parameters and buffers
    for k in w_ref:
        torch.testing.assert_close(w[k], w_ref[k], rtol=BN_RTOL, atol=BN_ATOL)


def test_sync_batchnorm_replaces_batchnorm_in_place():
    """Conversion keeps the state dict; in eval mode (and with no process group) it is BatchNorm itself."""
    from cadgrasp.models.scene_net import SceneNet, SceneNetConfig
    from cadgrasp.training.distributed import SyncBatchNorm, convert_sync_batchnorm

    torch.manual_seed(0)
    net = SceneNet(SceneNetConfig(width=4, depth=2, feature_dim=8))
    bns = [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    x = torch.randn(2, 4, 6, 6)
    for m in bns:  # non-trivial running statistics
        m.train()(x if m.num_features == 4 else torch.randn(2, m.num_features, 6, 6))
    before = {k: v.clone() for k, v in net.state_dict().items()}
    assert convert_sync_batchnorm(net) == len(bns) > 0
    assert not any(type(m) is torch.nn.BatchNorm2d for m in net.modules())
    assert sum(isinstance(m, SyncBatchNorm) for m in net.modules()) == len(bns)
    after = net.state_dict()
    assert after.keys() == before.keys() and all(torch.equal(after[k], before[k]) for k in before)
    sync = next(m for m in net.modules() if isinstance(m, SyncBatchNorm) and m.num_features == 4)
    ref = torch.nn.BatchNorm2d(4)
    ref.load_state_dict(sync.state_dict())
    for mode in (False, True):  # eval: running statistics; train without a group: batch statistics
        torch.testing.assert_close(sync.train(mode)(x), ref.train(mode)(x), rtol=0, atol=0)
