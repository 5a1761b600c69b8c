"""Retrain the learned stage 1 and ship only what beats the shipped weights on a validation split.

One call (``scripts/train_stage1.py``) trains the scene network with the wrist diffusion (task ``scene_wrist``: the
wrist model reads the scene network's features, so the two ship together or not at all) and the IBS diffusion
(``ibs``) on a training folder, each starting from the shipped weights when their sizes match (a fine-tune: no
session's compute is lost) or from scratch; measures the new and the shipped models with ``bench models`` on a
validation folder (object-disjoint from the training one: ``scripts/object_disjoint_split.py``); and ships a group
only when it beats the shipped one there (:func:`beats`): on average over the group's metrics, and on none of them
worse by more than ``tolerance``. The report and each shipped model's card record the data version, the steps,
the CPU-hours and the validation figures of both.
"""

import hashlib
import json
import platform
import resource
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch

from cadgrasp.atomic import atomic_write_bytes
from cadgrasp.bench.device import device_info
from cadgrasp.bench.models_bench import ModelsBenchConfig, bench_models
from cadgrasp.configs import check_fields
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import ConfigError
from cadgrasp.formats._io import atomic_write_json
from cadgrasp.models.pretrained import convert_pretrained, default_weights_dir, read_model_config
from cadgrasp.models.scene_net import SceneNet
from cadgrasp.models.scene_wrist import SceneWristConfig, SceneWristModel
from cadgrasp.models.wrist_diffusion import WristDiffusion
from cadgrasp.training import get_task, train

GROUPS = {
    "scene_wrist": {
        "kinds": {"scene_net": "scene_net", "wrist_diffusion": "wrist_diffusion"},
        "metrics": ("objectness_accuracy", "graspness_spearman", "wrist_recall@1", "wrist_recall@5"),
    },
    "ibs": {
        "kinds": {"ibs_diffusion": "."},
        "metrics": ("ibs_voxel_iou", "ibs_thumb_contact_f1", "ibs_other_contact_f1"),
    },
}
"""Each training task, the shipped kinds it makes (and their folders inside its run), and the ``bench models``
metrics that judge it (all higher-is-better)."""


@dataclass(frozen=True)
class ReleaseConfig:
    preset: str = "cpu"
    """Training preset of both tasks (``ci``, ``cpu``, ``gpu``)."""
    device: str = "cpu"
    steps: dict[str, int] = field(default_factory=dict)
    """Steps by task (``scene_wrist``, ``ibs``); a task not named trains its preset's steps."""
    lr: dict[str, float] = field(default_factory=dict)
    """Learning rate by task (a fine-tune may want less than its preset's); a task not named uses its preset's."""
    init: str = "shipped"
    """``shipped``: each task starts from the shipped weights when the preset's sizes are theirs (``scene_wrist`` from
    both shipped halves); ``none``: every task as its preset starts."""
    tasks: tuple[str, ...] = ("scene_wrist", "ibs")
    tolerance: float = 0.01
    """A group beats the shipped one if its metrics are better on average and none is worse by more than this."""
    max_views: int | None = None
    """Validation views ``bench models`` reads at most (None: all)."""
    bench_seed: int = 0
    bench: dict = field(default_factory=dict)
    """Other ``ModelsBenchConfig`` fields of both measurements (e.g. ``n_seeds``), the same for the new and the
    shipped models."""

    def __post_init__(self) -> None:
        if self.init not in ("shipped", "none"):
            raise ConfigError("ReleaseConfig", "init", self.init, "use shipped or none")
        bad = [t for t in self.tasks if t not in GROUPS]
        if bad or not self.tasks:
            raise ConfigError("ReleaseConfig", "tasks", self.tasks, f"use some of {', '.join(GROUPS)}")
        check_fields(self, ">= 0", "tolerance")


def data_version(root: Path) -> dict:
    """What a model was trained on: scene, grasp and view counts and a digest of the scene names and their grasp
    files' contents (the same data gives the same digest on any machine)."""
    layout = DatasetLayout(root)
    h = hashlib.sha256()
    n_grasp_files = 0
    for name in layout.scene_names():
        h.update(name.encode())
        g = layout.find_grasps(name)
        if g is not None:
            n_grasp_files += 1
            h.update(hashlib.sha256(Path(g).read_bytes()).digest())
    n_views = sum(1 for _ in layout.views_dir.glob("*/view_*.npz")) if layout.views_dir.is_dir() else 0
    views_cfg = layout.config("render")
    if views_cfg.is_file():  # how the views were made (plain or randomized) is part of what was trained on
        h.update(hashlib.sha256(views_cfg.read_bytes()).digest())
    return {
        "folder": str(root),
        "scenes": len(layout.scene_names()),
        "scenes_with_grasps": n_grasp_files,
        "views": n_views,
        "sha256": h.hexdigest()[:16],
    }


def beats(new: dict[str, float | None], shipped: dict[str, float | None], tolerance: float) -> tuple[bool, str]:
    """Whether metrics ``new`` beat ``shipped`` (both higher-is-better, by name): better on average over the metrics
    both have, and none worse by more than ``tolerance``; and why, in words."""
    names = [m for m in new if new[m] is not None and shipped.get(m) is not None]
    if not names:
        return False, "no metric to compare"
    diff = {m: float(new[m]) - float(shipped[m]) for m in names}
    worse = [m for m in names if diff[m] < -tolerance]
    mean = sum(diff.values()) / len(diff)
    what = ", ".join(f"{m} {diff[m]:+.4f}" for m in names)
    if worse:
        return False, f"worse on {', '.join(worse)} by more than {tolerance} ({what})"
    if mean <= 0:
        return False, f"not better on average ({what})"
    return True, f"better on average by {mean:+.4f} ({what})"


def _cpu_s() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _init_for(task: str, preset: str, init: str, runs: Path) -> tuple[str | None, dict]:
    """The weights a task starts from (``train --init``) and the preset overrides that give its model their config:
    the shipped IBS diffusion when the preset's network is its size; for ``scene_wrist`` a joint model made of the
    shipped scene network and wrist diffusion (``runs/init_scene_wrist``) when the preset's scene network is theirs in
    size, so a fine-tune starts from both halves (the height head kept); else (None, {}): the preset's own start
    (``cpu``: the shipped scene network and a fresh wrist MLP; ``gpu``: the official sizes from scratch)."""
    if init != "shipped":
        return None, {}
    if task == "ibs":
        shipped = default_weights_dir("ibs_diffusion")
        if not (shipped / "model.safetensors").is_file():
            return None, {}
        own = asdict(get_task(task).presets[preset][0])
        ship_cfg = read_model_config(shipped)["config"]
        keys = ("resolution", "extent_m", "base_channels", "norm", "hand_prior", "mode")
        return ("ibs_diffusion" if all(own.get(k) == ship_cfg.get(k) for k in keys) else None), {}
    s_dir, w_dir = default_weights_dir("scene_net"), default_weights_dir("wrist_diffusion")
    if not ((s_dir / "model.safetensors").is_file() and (w_dir / "model.safetensors").is_file()):
        return None, {}
    scene, wrist = SceneNet.from_pretrained(s_dir), WristDiffusion.from_pretrained(w_dir)
    want = get_task(task).presets[preset][0].scene
    size = ("width", "depth", "feature_dim")
    if any(getattr(scene.config, k) != getattr(want, k) for k in size):
        return None, {}
    cfg = SceneWristConfig(replace(scene.config, freeze_backbone=False), wrist.config)
    joint = SceneWristModel(cfg)
    joint.scene.load_state_dict(scene.state_dict())
    joint.wrist.load_state_dict(wrist.state_dict())
    folder = joint.save_pretrained(runs / "init_scene_wrist", extra={"made_from": [str(s_dir), str(w_dir)]})
    return str(folder), {"model.scene": cfg.scene, "model.wrist": cfg.wrist, "data.init_scene": None}


def release(
    train_dir: str | Path,
    val_dirs: str | Path | list[str | Path],
    runs: str | Path,
    config: ReleaseConfig | None = None,
    ship_to: str | Path | None = None,
) -> dict:
    """Train, measure on every folder of ``val_dirs`` beside the shipped weights, ship the groups that beat them on
    every one (into the package's weights, or ``ship_to``: a folder of ``<kind>/`` model folders); the report (also
    ``runs/release.json``). Several validation folders: e.g. the same scenes as plain and as domain-randomized views,
    so that a model made for real cameras is not shipped if it got worse on clean ones."""
    cfg = config or ReleaseConfig()
    runs = Path(runs)
    train_dir = Path(train_dir)
    vals = [Path(v) for v in (val_dirs if isinstance(val_dirs, list) else [val_dirs])]
    report: dict = {"config": asdict(cfg), "data": data_version(train_dir)}
    report["validation"] = {str(v): data_version(v) for v in vals}
    report["device"] = device_info(cfg.device)
    report["tasks"] = {}
    for task in cfg.tasks:
        init, overrides = _init_for(task, cfg.preset, cfg.init, runs)
        t0, c0 = time.perf_counter(), _cpu_s()
        summary = train(
            get_task(task),
            train_dir,
            cfg.preset,
            runs / task,
            steps=cfg.steps.get(task),
            device=cfg.device,
            resume=(runs / task / "checkpoint").exists(),
            overrides={**overrides, **({"lr": cfg.lr[task]} if task in cfg.lr else {})} or None,
            init=init,
        )
        # the cost of the run over every call that trained it (a resumed or finished run adds what this call spent)
        cost_file = runs / task / "release_cost.json"
        cost = json.loads(cost_file.read_text()) if cost_file.is_file() else {"cpu_s": 0.0, "wall_s": 0.0}
        cost = {"cpu_s": cost["cpu_s"] + _cpu_s() - c0, "wall_s": cost["wall_s"] + time.perf_counter() - t0}
        atomic_write_json(cost_file, cost)
        report["tasks"][task] = {
            "init": init,
            "steps": summary.get("steps"),
            "wall_s": round(cost["wall_s"], 1),
            "cpu_hours": round(cost["cpu_s"] / 3600, 4),
        }
    # the IBS figures (and their baselines, drawn from the training IBS) only judge an IBS model
    ibs = "ibs" in cfg.tasks
    skip = {} if ibs else {"ibs_weights": None}
    fixed = {
        "max_views": cfg.max_views,
        "seed": cfg.bench_seed,
        "device": cfg.device,
        "train": train_dir if ibs else None,
    }
    bench = ModelsBenchConfig(**{**cfg.bench, **skip, **fixed})
    weights = {}
    for task in cfg.tasks:
        for kind, sub in GROUPS[task]["kinds"].items():
            weights[f"{kind.split('_')[0]}_weights"] = str((runs / task / sub).resolve())
    shipped = {str(v): bench_models(v, bench)["metrics"] for v in vals}
    new = {str(v): bench_models(v, ModelsBenchConfig(**{**asdict(bench), **weights}))["metrics"] for v in vals}
    report["bench_shipped"], report["bench_new"] = shipped, new
    for task in cfg.tasks:
        names = GROUPS[task]["metrics"]
        a = {v: _metrics(new[v], names) for v in new}
        b = {v: _metrics(shipped[v], names) for v in shipped}
        verdicts = {v: beats(a[v], b[v], cfg.tolerance) for v in a}
        ok = all(won for won, _ in verdicts.values())
        why = "; ".join(f"{Path(v).name}: {w}" for v, (_, w) in verdicts.items())
        entry = report["tasks"][task]
        entry.update({"validation_new": a, "validation_shipped": b, "ship": ok, "why": why, "shipped_to": []})
        if ok:
            for kind, sub in GROUPS[task]["kinds"].items():
                dst = (Path(ship_to) / kind) if ship_to is not None else default_weights_dir(kind)
                src = runs / task / sub
                scene_dst = "scene_net" if ship_to is None else str((Path(ship_to) / "scene_net").resolve())
                extra = shipped_extra(kind, src, scene_dst) | {"release": _card_facts(report, task)}
                convert_pretrained(src, dst, dtype=torch.float16, extra=extra)
                atomic_write_bytes(dst / "MODEL_CARD.md", model_card(kind, report, task).encode())
                entry["shipped_to"].append(str(dst))
    runs.mkdir(parents=True, exist_ok=True)
    atomic_write_json(runs / "release.json", report)
    return report


def _metrics(report_metrics: dict, names: tuple[str, ...]) -> dict[str, float | None]:
    return {m: (report_metrics.get(m) or {}).get("model") for m in names}


def shipped_extra(kind: str, run: Path, scene_weights: str = "scene_net") -> dict:
    """What a shipped copy of the model folder ``run`` (of ``kind``) records beyond its run's extra: a wrist model
    names the scene network shipped with it (``scene_weights``: ``scene_net``, the package's, or its folder) as the
    one its features come from, the run it was trained on kept as ``trained_on_scene_net``; other kinds nothing."""
    if kind != "wrist_diffusion":
        return {}
    data = dict(read_model_config(run)["extra"].get("data", {}))
    source = data.get("scene_weights")
    data["scene_weights"] = scene_weights
    return {"data": data, "trained_on_scene_net": source}


def _card_facts(report: dict, task: str) -> dict:
    t = report["tasks"][task]
    return {
        "data": report["data"],
        "validation_data": report["validation"],
        "steps": t["steps"],
        "cpu_hours": t["cpu_hours"],
        "init": t["init"],
        "validation_new": t["validation_new"],
        "validation_shipped_before": t["validation_shipped"],
    }


def model_card(kind: str, report: dict, task: str) -> str:
    """The model card of a shipped model: what it was trained on, how long, and its validation figures against the
    weights it replaced, per validation folder."""
    t, cfg, dev = report["tasks"][task], report["config"], report["device"]
    d = report["data"]
    data = f"`{d['folder']}`: {d['scenes']} scenes, {d['scenes_with_grasps']} with grasps, {d['views']} views"
    hw = f"{dev.get('cpu')} ({dev.get('cpu_count')} cores), torch {dev.get('torch')}, {platform.python_version()}"
    vals = " ".join(f"`{v}`" for v in report["validation"])
    tables = []
    for v, facts in report["validation"].items():
        rows = "\n".join(
            f"| {m} | {_fmt(x)} | {_fmt(t['validation_shipped'][v][m])} |" for m, x in t["validation_new"][v].items()
        )
        tables.append(
            f"On `{v}` ({facts['scenes']} scenes, {facts['views']} views, digest `{facts['sha256']}`):\n\n"
            f"| metric | these weights | the weights before |\n|---|---|---|\n{rows}\n"
        )
    return f"""# {kind}: shipped default weights

Trained and chosen by `python scripts/train_stage1.py {d["folder"]} {vals} --preset {cfg["preset"]}`
(`cadgrasp.bench.release`): task `{task}`, shipped because it beat the weights it replaces on every validation
folder: {t["why"]}.

| | |
|---|---|
| data | {data} (digest `{d["sha256"]}`) |
| preset / steps | `{cfg["preset"]}` / {t["steps"]} |
| started from | {t["init"] or "the preset initialisation"} |
| CPU-hours / wall | {t["cpu_hours"]} h / {t["wall_s"]} s |
| hardware | {hw}, {cfg["device"]} |

Validation (`cadgrasp bench models VAL`, the same views for both; the validation folders are object-disjoint from
the data):

{chr(10).join(tables)}"""


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.4f}"
