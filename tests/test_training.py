"""The generic trainer on a toy task: loss falls, resume is bit-identical, logs and picture, run-folder rules, CLI."""

import json
import os
import signal
from dataclasses import dataclass, replace
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from torch import nn
from torch.utils.data import Dataset

from cadgrasp.cli.main import main
from cadgrasp.errors import CadGraspError, ConfigError, UnknownNameError
from cadgrasp.models import PretrainedModel
from cadgrasp.models.pretrained import state_dicts_equal
from cadgrasp.training import (
    TASKS,
    TaskUnavailableError,
    TrainingInterrupted,
    TrainPreset,
    TrainTask,
    register_task,
    train,
    unregister_task,
)
from cadgrasp.training.metrics_log import read_metrics
from cadgrasp.training.trainer import WarmupCosine, epoch_batches

TIME_FIELDS = {"samples_per_s", "elapsed_s"}


@dataclass(frozen=True)
class MLPConfig:
    hidden: int = 32
    """Hidden units."""
    dropout: float = 0.1
    """Dropout (draws from torch's global generator, which a resumed run must restore)."""


class ToyRegressor(PretrainedModel):
    kind = "test_toy_regressor"
    config_class = MLPConfig

    def __init__(self, config: MLPConfig) -> None:
        super().__init__(config)
        h = config.hidden
        self.net = nn.Sequential(nn.Linear(3, h), nn.SiLU(), nn.Dropout(config.dropout), nn.Linear(h, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, 3) -> (B,)
        return self.net(x)[:, 0]


@dataclass(frozen=True)
class ToyDataConfig:
    n: int = 40
    """Samples."""
    noise: float = 0.01
    """Per-epoch label noise (so the epoch a sample is drawn in matters)."""


class ToyDataset(Dataset):
    """y = sin(2 x0) + x1 x2 on fixed inputs, plus noise seeded by (index, epoch)."""

    def __init__(self, cfg: ToyDataConfig) -> None:
        g = torch.Generator().manual_seed(123)
        self.x = torch.rand(cfg.n, 3, generator=g) * 2 - 1
        self.y = torch.sin(2 * self.x[:, 0]) + self.x[:, 1] * self.x[:, 2]
        self.noise, self.epoch = cfg.noise, 0
        self.items = [type("Item", (), {"scene": f"toy_{i % 4}"})() for i in range(cfg.n)]

    def __len__(self) -> int:
        return len(self.x)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        g = torch.Generator().manual_seed(1000 * self.epoch + i)
        return {"x": self.x[i], "y": self.y[i] + self.noise * torch.randn((), generator=g)}


class ToyTask:
    name = "toy"

    def __init__(self, steps: int = 40, fail_at: int | None = None, sigint_at: int | None = None, **kw) -> None:
        settings = dict(batch_size=16, lr=2e-2, warmup_steps=5, lr_min=1e-4, ema_decay=0.95, log_every=5)
        preset = TrainPreset(steps=steps, **(settings | {"checkpoint_every": 10} | kw))
        self.presets = {"ci": (MLPConfig(), ToyDataConfig(), preset)}
        self.fail_at, self.sigint_at, self.calls = fail_at, sigint_at, 0

    def build_model(self, cfg: MLPConfig) -> ToyRegressor:
        return ToyRegressor(cfg)

    def build_dataset(self, data_dir: Path, cfg: ToyDataConfig, split_scenes) -> ToyDataset:
        return ToyDataset(cfg)

    def collate(self, items: list[dict]) -> dict[str, torch.Tensor]:
        return {k: torch.stack([it[k] for it in items]) for k in items[0]}

    def loss(self, model: ToyRegressor, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        self.calls += 1
        if self.fail_at is not None and self.calls == self.fail_at:
            raise RuntimeError("simulated crash")
        if self.sigint_at is not None and self.calls == self.sigint_at:
            os.kill(os.getpid(), signal.SIGINT)  # as Ctrl-C: the step finishes, then the trainer stops
        x = batch["x"] + 0.01 * torch.randn_like(batch["x"])  # input jitter: global generator again
        err = model(x) - batch["y"]
        mse = (err**2).mean()
        return {"loss": mse, "mae": err.abs().mean()}


def _run(tmp_path: Path, name: str, task: ToyTask | None = None, **kw) -> dict:
    return train(task or ToyTask(), tmp_path / "data", "ci", tmp_path / name, **kw)


def _rows(run: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIME_FIELDS} for r in read_metrics(run / "metrics.jsonl")]


def _same_run(a: Path, b: Path) -> None:
    assert (a / "model.safetensors").read_bytes() == (b / "model.safetensors").read_bytes()
    sa = torch.load(a / "checkpoint" / "trainer_state.pt", weights_only=True)
    sb = torch.load(b / "checkpoint" / "trainer_state.pt", weights_only=True)
    assert state_dicts_equal(sa["model"], sb["model"])  # the raw (non-EMA) weights too
    assert _rows(a) == _rows(b)


def test_loss_falls_and_the_run_folder_is_complete(tmp_path):
    s = _run(tmp_path, "run", ToyTask(steps=100))
    run = tmp_path / "run"
    rows = read_metrics(run / "metrics.jsonl")
    assert [r["step"] for r in rows] == list(range(5, 101, 5))
    assert {"step", "epoch", "lr", "loss", "mae", "grad_norm", "samples_per_s", "elapsed_s"} <= set(rows[0])
    # The toy target's variance is ~0.5. Measured (torch 2.13 CPU): 0.53 -> 0.038 (14x) in training (dropout
    # on), 0.031 (17x) for the saved EMA model on the clean data; required: 8x and 10x.
    assert rows[-1]["loss"] < rows[0]["loss"] / 8, (rows[0]["loss"], rows[-1]["loss"])
    assert s["final_loss"] == rows[-1]["loss"] and s["steps"] == 100 and s["samples_per_s"] > 0
    # The schedule: warmup to the peak, cosine down to lr_min at the end.
    assert rows[0]["lr"] < 2e-2 and max(r["lr"] for r in rows) > 1.9e-2 and rows[-1]["lr"] < 5e-4
    meta = json.loads((run / "config.json").read_text())
    ex = meta["extra"]
    assert ex["steps"] == 100 and ex["preset"] == "ci" and ex["device"] == "cpu" and ex["samples_per_s"] > 0
    assert ex["dataset_scenes"] == ["toy_0", "toy_1", "toy_2", "toy_3"] and ex["dataset_items"] == 40
    assert ex["data_dir"] == str((tmp_path / "data").resolve()) and ex["wall_s"] > 0
    # The saved model is the EMA average, and it is what from_pretrained gives.
    st = torch.load(run / "checkpoint" / "trainer_state.pt", weights_only=True)
    m = PretrainedModel.from_pretrained(run)
    assert isinstance(m, ToyRegressor) and state_dicts_equal(m.state_dict(), st["ema"]["shadow"])
    assert not state_dicts_equal(m.state_dict(), st["model"])
    assert state_dicts_equal(PretrainedModel.from_pretrained(run / "checkpoint").state_dict(), m.state_dict())
    ds = ToyDataset(ToyDataConfig())
    with torch.no_grad():
        assert ((m(ds.x) - ds.y) ** 2).mean() < rows[0]["loss"] / 10


def test_loss_png_is_a_readable_picture(tmp_path):
    from PIL import Image

    _run(tmp_path, "run", ToyTask(steps=20))
    img = Image.open(tmp_path / "run" / "loss.png")
    img.load()
    assert img.format == "PNG" and img.size == (900, 540)
    colors = img.convert("RGB").getcolors(1 << 20)
    assert colors is not None and len(colors) > 20  # axes, labels, two coloured curves: not a blank canvas
    rgb = {c for _, c in colors}
    assert (31, 119, 180) in rgb and (255, 127, 14) in rgb  # the loss and mae curves


def test_crash_then_resume_equals_an_uninterrupted_run(tmp_path):
    _run(tmp_path, "a")
    with pytest.raises(RuntimeError, match="simulated crash"):
        _run(tmp_path, "b", ToyTask(fail_at=26))  # checkpoint at step 20, mid-epoch (2 batches per epoch)
    st = torch.load(tmp_path / "b" / "checkpoint" / "trainer_state.pt", weights_only=True)
    assert st["step"] == 20 and max(r["step"] for r in read_metrics(tmp_path / "b" / "metrics.jsonl")) == 25
    s = _run(tmp_path, "b", resume=True)
    assert s["resumed_from"] == 20 and s["steps_this_run"] == 20
    _same_run(tmp_path / "a", tmp_path / "b")


@pytest.mark.slow
def test_ctrl_c_checkpoints_mid_epoch_and_resume_is_bit_identical(tmp_path):
    # One data worker process (started per epoch), 160 samples = 10 batches per epoch.
    kw = {"overrides": {"data.n": 160}}
    _run(tmp_path, "a", ToyTask(num_workers=1), **kw)
    with pytest.raises(TrainingInterrupted, match="interrupted at step 13 of 40.*--resume") as info:
        _run(tmp_path, "b", ToyTask(sigint_at=13, num_workers=1), **kw)
    assert info.value.step == 13 and info.value.checkpoint == tmp_path / "b" / "checkpoint"
    st = torch.load(tmp_path / "b" / "checkpoint" / "trainer_state.pt", weights_only=True)
    assert (st["step"], st["epoch"], st["batch"]) == (13, 1, 3)
    _run(tmp_path, "b", ToyTask(num_workers=1), resume=True, **kw)
    _same_run(tmp_path / "a", tmp_path / "b")
    # Resuming a finished run trains nothing and leaves the same model.
    before = (tmp_path / "b" / "model.safetensors").read_bytes()
    s = _run(tmp_path, "b", ToyTask(num_workers=1), resume=True, **kw)
    assert s["steps_this_run"] == 0 and (tmp_path / "b" / "model.safetensors").read_bytes() == before


@pytest.mark.slow
def test_same_seed_same_weights_other_seed_other_weights(tmp_path):
    _run(tmp_path, "a", ToyTask(steps=10))
    _run(tmp_path, "b", ToyTask(steps=10))
    _run(tmp_path, "c", ToyTask(steps=10, seed=1))
    a, b, c = (load_file(tmp_path / n / "model.safetensors") for n in "abc")
    assert state_dicts_equal(a, b) and not state_dicts_equal(a, c)


def test_run_folder_rules(tmp_path):
    _run(tmp_path, "run", ToyTask(steps=10))
    with pytest.raises(CadGraspError, match="holds a finished run with these settings.*--resume.*--overwrite"):
        _run(tmp_path, "run", ToyTask(steps=10))
    with pytest.raises(CadGraspError, match=r"other settings \(differing: train.lr, train.steps\).*--overwrite"):
        _run(tmp_path, "run", ToyTask(steps=12), overrides={"lr": 0.01}, resume=True)
    with pytest.raises(CadGraspError, match="differing: model.hidden"):
        _run(tmp_path, "run", ToyTask(steps=10), overrides={"model.hidden": 8})
    s = _run(tmp_path, "run", ToyTask(steps=10), overrides={"model.hidden": 8}, overwrite=True)
    assert s["steps_this_run"] == 10 and json.loads((tmp_path / "run" / "config.json").read_text())["config"] == {
        "hidden": 8,
        "dropout": 0.1,
    }
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(CadGraspError, match="not empty and holds no training run"):
        _run(tmp_path, "other", overwrite=True)
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_init_starts_from_a_model_folder_and_is_part_of_the_settings(tmp_path):
    first = _run(tmp_path, "first", ToyTask(steps=10))
    _run(tmp_path, "scratch", ToyTask(steps=4))
    s = _run(tmp_path, "tuned", ToyTask(steps=4), init=tmp_path / "first")
    # started from the trained weights: the same 4 steps log a loss well below a run from scratch (measured 0.28 vs
    # 0.56) and below where the first run was at its own first log line (0.53)
    tuned, scratch = _rows(tmp_path / "tuned")[0]["loss"], _rows(tmp_path / "scratch")[0]["loss"]
    assert tuned < 0.7 * scratch and tuned < 0.7 * _rows(tmp_path / "first")[0]["loss"] and s["steps"] == 4
    rec = json.loads((tmp_path / "tuned" / "config.json").read_text())["extra"]["init"]
    src_sha = json.loads((tmp_path / "first" / "config.json").read_text())["sha256"]
    assert rec["sha256"] == src_sha and rec["path"] == str((tmp_path / "first").resolve()) and first["steps"] == 10
    with pytest.raises(CadGraspError, match="other settings"):  # the same folder without the init is another run
        _run(tmp_path, "tuned", ToyTask(steps=4), resume=True)
    with pytest.raises(ConfigError, match="do not fit this preset's model"):
        _run(tmp_path, "bad", ToyTask(steps=4), overrides={"model.hidden": 8}, init=tmp_path / "first")


def test_a_failed_start_leaves_no_run_behind(tmp_path):
    class NoData(ToyTask):
        def build_dataset(self, data_dir, cfg, split_scenes):
            raise CadGraspError("no labels here")

    with pytest.raises(CadGraspError, match="no labels here"):
        _run(tmp_path, "run", NoData(steps=4))
    assert not (tmp_path / "run" / "run.json").exists()
    assert _run(tmp_path, "run", ToyTask(steps=4))["steps_this_run"] == 4  # no --resume or --overwrite needed
    with pytest.raises(CadGraspError, match="pass --resume"):
        _run(tmp_path, "run", ToyTask(steps=4))


def test_bad_overrides_presets_and_tasks(tmp_path):
    with pytest.raises(UnknownNameError, match="unknown preset of training task 'toy' 'gpu'; available: ci"):
        train(ToyTask(), tmp_path, "gpu", tmp_path / "r")
    with pytest.raises(CadGraspError, match="MLPConfig has no such field"):
        _run(tmp_path, "r", overrides={"model.depth": 3})
    with pytest.raises(ConfigError, match="TrainPreset.batch_size = 0"):
        _run(tmp_path, "r", overrides={"batch_size": 0})
    bad = ToyTask(steps=3)
    bad.loss = lambda model, batch: {"mse": torch.zeros(())}
    with pytest.raises(CadGraspError, match="'loss' is a scalar tensor"):
        _run(tmp_path, "r2", bad)


@pytest.mark.parametrize(
    ("field", "value"),
    [("steps", 0), ("lr", -1.0), ("lr_min", 1.0), ("ema_decay", 1.0), ("precision", "fp16"), ("warmup_steps", -1)],
)
def test_train_preset_validates(field, value):
    # TypeError: under the test suite's runtime type checks a value outside a Literal fails before __post_init__.
    with pytest.raises((ConfigError, TypeError), match=f"TrainPreset.{field}|{field}"):
        replace(TrainPreset(steps=10, batch_size=2, lr=1e-3), **{field: value})


def test_schedule_and_epoch_order():
    f = WarmupCosine(warmup=4, steps=20, min_ratio=0.01)
    assert f(0) == 0.25 and f(3) == 1.0 and f(4) == 1.0 and abs(f(19) - 0.01) < 1e-12
    assert all(f(s) >= f(s + 1) for s in range(4, 19))
    b0 = epoch_batches(40, 16, 0, 0)
    assert [len(b) for b in b0] == [16, 16] and len(set(sum(b0, []))) == 32
    assert b0 == epoch_batches(40, 16, 0, 0) and b0 != epoch_batches(40, 16, 0, 1)
    assert [len(b) for b in epoch_batches(5, 16, 0, 0)] == [5]


def test_nonfinite_gradients_are_zeroed_and_counted(tmp_path):
    class NaNTask(ToyTask):
        def loss(self, model, batch):
            out = super().loss(model, batch)
            if self.calls == 3:  # a NaN gradient on the last layer's bias only
                out["loss"] = out["loss"] + model.net[3].bias.sum() * torch.tensor(float("nan"))
            return out

    _run(tmp_path, "run", NaNTask(steps=10, ema_decay=None))
    rows = read_metrics(tmp_path / "run" / "metrics.jsonl")
    assert rows[0]["nonfinite_grad_steps"] == 1 and rows[1]["nonfinite_grad_steps"] == 0
    assert rows[0]["loss"] is None  # the logged NaN mean is null, the file stays valid JSON
    m = PretrainedModel.from_pretrained(tmp_path / "run")
    assert all(torch.isfinite(p).all() for p in m.parameters())


def test_bf16_autocast_runs_on_cpu(tmp_path):
    s = _run(tmp_path, "run", ToyTask(steps=10, precision="bf16"))
    assert s["final_loss"] is not None and s["final_loss"] > 0
    assert all(p.dtype == torch.float32 for p in PretrainedModel.from_pretrained(tmp_path / "run").parameters())


def test_task_registry_is_lazy_and_a_missing_module_breaks_only_itself(monkeypatch):
    from cadgrasp.training import tasks

    assert list(TASKS)[:3] == ["scene", "wrist", "ibs"]
    monkeypatch.setitem(tasks.TASK_MODULES, "ghost", "cadgrasp.training.ghost_task")
    assert "ghost" in TASKS and "ghost" not in tasks.available_tasks()
    with pytest.raises(TaskUnavailableError, match="'ghost' is not available.*ghost_task is missing"):
        TASKS["ghost"]
    with pytest.raises(UnknownNameError, match="unknown training task 'nope'"):
        TASKS["nope"]
    toy = register_task(ToyTask())
    try:
        assert TASKS["toy"] is toy and isinstance(toy, TrainTask)
        with pytest.raises(CadGraspError, match="registered already"):
            register_task(ToyTask())
    finally:
        unregister_task("toy")
    assert "toy" not in TASKS


@pytest.fixture
def toy_cli(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "toy_00000.json").write_text("{}")  # the CLI checks DATA is a dataset folder first
    register_task(ToyTask(steps=10), replace=True)
    yield data
    unregister_task("toy")


def test_cli_trains_and_reports(toy_cli, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "toy", str(toy_cli), "--preset", "ci", "--out", str(out), "--steps", "6", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["steps"] == 6 and s["task"] == "toy" and (out / "model.safetensors").is_file()
    assert main(["train", "toy", str(toy_cli), "--preset", "ci", "--out", str(out), "--steps", "6"]) == 2
    assert "pass --resume" in capsys.readouterr().err
    assert main(["train", "toy", str(toy_cli), "--preset", "ci", "--out", str(out), "--steps", "6", "--resume"]) == 0
    assert "trained toy (preset ci) for 6 steps on cpu" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "nope", "{data}", "--preset", "ci", "--out", "{out}"], "unknown training task 'nope'"),
        (["train", "toy", "{data}/missing", "--preset", "ci", "--out", "{out}"], "no such dataset folder"),
        (["train", "toy", "{data}", "--preset", "huge", "--out", "{out}"], "unknown --preset of task toy 'huge'"),
        (["train", "toy", "{data}", "--preset", "ci", "--out", "{out}", "--steps", "0"], "must be >= 1"),
        (["train", "toy", "{data}", "--out", "{out}"], "--preset"),
        (["train", "toy", "{data}", "--preset", "ci", "--out", "{out}", "--device", "tpu"], "use cpu, cuda"),
    ],
)
def test_cli_refuses_bad_input_with_exit_2(toy_cli, tmp_path, capsys, args, message):
    argv = [a.format(data=toy_cli, out=tmp_path / "run") for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "run").exists()


def test_cli_help_lists_the_flags(capsys):
    assert main(["train", "--help"]) == 0
    out = capsys.readouterr().out
    assert all(
        f in out for f in ("--preset", "--out", "--steps", "--device", "--resume", "--overwrite", "TASK", "DATA")
    )


@pytest.mark.gpu
def test_train_on_cuda_with_bf16_and_resume(tmp_path):
    kw = {"device": "cuda", "overrides": {"precision": "bf16"}}
    with pytest.raises(TrainingInterrupted):
        _run(tmp_path, "run", ToyTask(steps=30, sigint_at=12), **kw)
    s = _run(tmp_path, "run", ToyTask(steps=30), resume=True, **kw)
    assert s["resumed_from"] == 12 and s["device"] == "cuda" and s["final_loss"] < s["first_loss"]
    m = PretrainedModel.from_pretrained(tmp_path / "run", device="cuda")
    assert next(m.parameters()).device.type == "cuda"
    ds = ToyDataset(ToyDataConfig())
    with torch.no_grad():
        assert torch.isfinite(m(ds.x.cuda())).all()
