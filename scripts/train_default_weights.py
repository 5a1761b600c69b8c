"""Retrain the shipped default stage-1 weights (``src/cadgrasp/models/weights/<kind>/``) and their model cards.

usage: python scripts/train_default_weights.py TRAIN_DATA --runs RUNS [--test TEST_DATA] [--bench-train DATA]
       [--scenes A,B,...] [--preset cpu] [--scene-steps N] [--wrist-steps N] [--joint-steps N] [--ibs-steps N]
       [--only scene_wrist,ibs | scene,wrist,ibs] [--init TASK=MODEL ...] [--device cpu] [--no-ship]

1. trains ``scene_wrist`` (the scene network and the wrist diffusion together, the default and the official
   loss; ``--joint-steps``) into RUNS/scene_wrist, whose halves RUNS/scene_wrist/scene_net and
   RUNS/scene_wrist/wrist_diffusion become the shipped ``scene_net`` and ``wrist_diffusion``; or (``--only
   scene,wrist``) ``scene`` into RUNS/scene, then ``wrist`` on its frozen features (``data.scene_weights`` =
   RUNS/scene) into RUNS/wrist; and ``ibs`` into RUNS/ibs; every run is resumable (rerun the same command
   after an interruption);
2. re-saves each final model as fp16 shipped weights (``convert_pretrained``), the source run's checksum kept;
3. runs ``cadgrasp bench models`` on TEST_DATA (default: TRAIN_DATA, then the card says the numbers are
   in-sample) with the new weights (``--bench-train``: the training IBS of the IBS baselines, which must not hold
   the test scenes) and writes a model card per model (data, steps, hardware, wall time, the metrics beside
   their baselines). The shipped wrist model records the shipped scene network (``scene_net``) as the one whose
   features it was trained on.

Run it with ``OMP_NUM_THREADS=1`` on a shared CPU machine (one thread was 3-6x faster than two there).
"""

import argparse
import json
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import torch

from cadgrasp.bench.device import device_info
from cadgrasp.bench.release import shipped_extra
from cadgrasp.models.pretrained import convert_pretrained, default_weights_dir, read_model_config
from cadgrasp.training import get_task, train

KINDS = {"scene": "scene_net", "wrist": "wrist_diffusion", "ibs": "ibs_diffusion"}
JOINT_HALVES = {"scene": "scene_net", "wrist": "wrist_diffusion"}
"""The shipped kinds a ``scene_wrist`` run exports, by task: RUNS/scene_wrist/<folder>."""
METRICS = {
    "scene": ("objectness_accuracy", "graspness_spearman"),
    "wrist": ("wrist_recall@1", "wrist_recall@5"),
    "ibs": ("ibs_voxel_iou", "ibs_thumb_contact_f1", "ibs_other_contact_f1"),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("train_data", type=Path)
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--test", type=Path, default=None)
    ap.add_argument("--bench-train", type=Path, default=None, help="training data of the IBS baselines")
    ap.add_argument("--scenes", default=None, help="comma-separated training scenes (default: all of TRAIN_DATA)")
    ap.add_argument(
        "--holdout",
        default=None,
        help="comma-separated scenes of TRAIN_DATA held out: training uses the others, the bench runs on these "
        "(copied to RUNS/heldout) with the IBS baselines from the others (RUNS/train_subset)",
    )
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--scene-steps", type=int, default=None)
    ap.add_argument("--wrist-steps", type=int, default=None)
    ap.add_argument("--joint-steps", type=int, default=None, help="steps of the scene_wrist run")
    ap.add_argument("--ibs-steps", type=int, default=None)
    ap.add_argument("--only", default="scene_wrist,ibs")
    ap.add_argument("--device", default="cpu")
    ap.add_argument(
        "--init",
        action="append",
        default=[],
        metavar="TASK=MODEL",
        help="start TASK's run from MODEL's weights (train --init; fine-tuning on grown data); repeatable",
    )
    ap.add_argument("--no-ship", action="store_true", help="train and bench only; leave the shipped weights")
    a = ap.parse_args()
    only = a.only.split(",")
    steps = {"scene": a.scene_steps, "wrist": a.wrist_steps, "scene_wrist": a.joint_steps, "ibs": a.ibs_steps}
    if "scene_wrist" in only and ({"scene", "wrist"} & set(only)):
        ap.error("--only: scene_wrist trains the scene network and the wrist model; do not add scene or wrist")
    runs = {t: a.runs / t for t in KINDS}
    if "scene_wrist" in only or (a.runs / "scene_wrist" / "model.safetensors").exists():
        runs.update({t: a.runs / "scene_wrist" / f for t, f in JOINT_HALVES.items()})
    scenes = tuple(a.scenes.split(",")) if a.scenes else None
    if a.holdout:
        held = a.holdout.split(",")
        every = sorted(p.stem for p in a.train_data.glob("*.json") if not p.name.startswith(("generate-", "config")))
        scenes = tuple(s for s in every if s not in held)
        a.test, a.bench_train = (
            subset(a.train_data, held, a.runs / "heldout"),
            subset(a.train_data, scenes, a.runs / "train_subset"),
        )
    inits = dict(kv.split("=", 1) for kv in a.init)
    summaries = {}
    for task in ("scene", "wrist", "scene_wrist", "ibs"):
        if task not in only:
            continue
        overrides = {"data.scene_weights": str((a.runs / "scene").resolve())} if task == "wrist" else None
        out = a.runs / task
        resume = (out / "checkpoint").exists()
        print(f"== train {task} ({a.preset}, steps {steps[task] or 'preset'}) -> {out}", flush=True)
        summaries[task] = train(
            get_task(task),
            a.train_data,
            a.preset,
            out,
            steps=steps[task],
            device=a.device,
            resume=resume,
            overrides=overrides,
            scenes=scenes,
            init=inits.get(task),
        )
        if not a.no_ship:
            for t in JOINT_HALVES if task == "scene_wrist" else (task,):
                dst = default_weights_dir(KINDS[t])
                convert_pretrained(runs[t], dst, dtype=torch.float16, extra=shipped_extra(KINDS[t], runs[t]))
                print(f"   shipped {runs[t]} -> {dst}", flush=True)
    test = a.test or a.train_data
    cmd = [sys.executable, "-m", "cadgrasp.cli.main", "bench", "models", str(test), "--json", "--threads", "1"]
    if a.bench_train:
        cmd += ["--train", str(a.bench_train)]
    for task in ("scene", "wrist", "ibs"):
        if (runs[task] / "model.safetensors").exists():
            cmd += [f"--{task}-weights", str(runs[task])]
    print("== " + " ".join(cmd), flush=True)
    bench = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
    (a.runs / "bench_models.json").write_text(json.dumps(bench, indent=1))
    if a.no_ship:
        return
    for task in only:
        for t in JOINT_HALVES if task == "scene_wrist" else (task,):
            card(t, a, test, bench)


def subset(data: Path, scenes, out: Path) -> Path:
    """A dataset folder ``out`` holding only ``scenes`` of ``data`` (scene files, grasps, views, labels)."""
    for s in scenes:
        for src, dst in [
            (data / f"{s}.json", out / f"{s}.json"),
            (data / "grasps" / f"{s}.npz", out / "grasps" / f"{s}.npz"),
            (data / "ibs" / f"{s}.npz", out / "ibs" / f"{s}.npz"),
            (data / "views" / s, out / "views" / s),
            (data / "graspness" / s, out / "graspness" / s),
        ]:
            if src.is_dir():
                shutil.copytree(src, dst, dirs_exist_ok=True)
            elif src.exists():
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, dst)
    return out


def card(task: str, a: argparse.Namespace, test: Path, bench: dict) -> None:
    kind = KINDS[task]
    cfg = read_model_config(default_weights_dir(kind))
    extra = cfg.get("extra", {})
    rows, behind = [], []
    for m in METRICS[task]:
        v = bench.get("metrics", {}).get(m)
        if v is not None:
            mv, bv = v.get("model"), v.get("baseline")
            if mv is not None and bv is not None and not (mv > bv if v.get("higher_is_better", True) else mv < bv):
                behind.append(m)
            rows.append(f"| {m} | {_fmt(v.get('model'))} | {_fmt(v.get('baseline'))} ({v.get('baseline_name', '')}) |")
    in_sample = (
        "in-sample (the training data: these numbers do not measure generalisation)"
        if test == a.train_data
        else "held out"
    )
    dev = device_info(a.device)
    status = (
        "not ahead of its non-learned baseline on " + ", ".join(behind)
        if behind
        else "ahead of its non-learned baseline on every metric"
    )
    n_scenes = len(extra.get("dataset_scenes", []) or [])
    joint = " (the scene network and the wrist diffusion together)" if extra.get("joint_task") else ""
    init = extra.get("init")
    started = (
        f"`{init['path']}` (sha256 `{init['sha256'][:16]}`, fine-tuned)" if init else "initialisation of the preset"
    )
    hw = f"{dev['cpu']} ({dev['cpu_count']} cores), torch {dev['torch']}, {platform.python_version()}, {a.device}"
    text = f"""# {kind}: shipped default weights

Trained and written by (`OMP_NUM_THREADS=1`):

```
python scripts/train_default_weights.py {" ".join(sys.argv[1:])}
```

| | |
|---|---|
| data | `{a.train_data}` ({extra.get("dataset_items", "?")} items, {n_scenes} scenes) |
| training task | `{extra.get("joint_task") or task}`{joint} |
| preset / steps | `{extra.get("preset", a.preset)}` / {extra.get("steps", "?")} |
| started from | {started} |
| wall time | {_fmt(extra.get("wall_s"))} s ({_fmt(extra.get("samples_per_s"))} samples/s) |
| hardware | {hw} |
| weights | fp16 safetensors, sha256 `{cfg.get("sha256", "?")}` |

**Status: {status}.** Trained briefly on the
CPU on thin data (see the data row): a first version, to be retrained as the data grows.

Offline metrics (`cadgrasp bench models {test} --json`, {in_sample}):

| metric | model | baseline |
|---|---|---|
{chr(10).join(rows) or "| (none measured) | | |"}

Sampler and time per item: `{json.dumps(bench.get("timing", {}))}`
"""
    (default_weights_dir(kind) / "MODEL_CARD.md").write_text(text)


def _fmt(x) -> str:
    # 4 decimals near 1, where 3 would print an accuracy of 0.9998 as 1.000
    return "n/a" if x is None else (f"{x:.{4 if 0.99 < abs(x) < 1 else 3}f}" if isinstance(x, float) else str(x))


if __name__ == "__main__":
    main()
