"""Retrain the shipped default stage-1 weights (``src/cadgrasp/models/weights/<kind>/``) and their model cards.

usage: python scripts/train_default_weights.py TRAIN_DATA --runs RUNS [--test TEST_DATA] [--preset cpu]
       [--scene-steps N] [--wrist-steps N] [--ibs-steps N] [--only scene,wrist,ibs] [--device cpu]

1. trains ``scene`` (preset, ``--scene-steps``) into RUNS/scene, then ``wrist`` on its frozen features
   (``data.scene_weights`` = RUNS/scene) into RUNS/wrist, and ``ibs`` into RUNS/ibs; every run is resumable
   (rerun the same command after an interruption);
2. re-saves each final model as fp16 shipped weights (``convert_pretrained``), the source run's checksum kept;
3. runs ``cadgrasp bench models`` on TEST_DATA (default: TRAIN_DATA, then the card says the numbers are
   in-sample) with the new weights and writes a model card per model (data, steps, hardware, wall time, the
   metrics beside their baselines).
"""

import argparse
import json
import platform
import subprocess
import sys
from pathlib import Path

import torch

from cadgrasp.bench.device import device_info
from cadgrasp.models.pretrained import convert_pretrained, default_weights_dir, read_model_config
from cadgrasp.training import get_task, train

KINDS = {"scene": "scene_net", "wrist": "wrist_diffusion", "ibs": "ibs_diffusion"}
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
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--scene-steps", type=int, default=None)
    ap.add_argument("--wrist-steps", type=int, default=None)
    ap.add_argument("--ibs-steps", type=int, default=None)
    ap.add_argument("--only", default="scene,wrist,ibs")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--no-ship", action="store_true", help="train and bench only; leave the shipped weights")
    a = ap.parse_args()
    only = a.only.split(",")
    steps = {"scene": a.scene_steps, "wrist": a.wrist_steps, "ibs": a.ibs_steps}
    summaries = {}
    for task in ("scene", "wrist", "ibs"):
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
        )
        if not a.no_ship:
            dst = default_weights_dir(KINDS[task])
            convert_pretrained(out, dst, dtype=torch.float16)
            print(f"   shipped -> {dst}", flush=True)
    test = a.test or a.train_data
    cmd = [sys.executable, "-m", "cadgrasp.cli.main", "bench", "models", str(test), "--json"]
    for task in ("scene", "wrist", "ibs"):
        if (a.runs / task / "model.safetensors").exists():
            cmd += [f"--{task}-weights", str(a.runs / task)]
    print("== " + " ".join(cmd), flush=True)
    bench = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
    (a.runs / "bench_models.json").write_text(json.dumps(bench, indent=1))
    if a.no_ship:
        return
    for task in only:
        card(task, a, test, bench)


def card(task: str, a: argparse.Namespace, test: Path, bench: dict) -> None:
    kind = KINDS[task]
    cfg = read_model_config(default_weights_dir(kind))
    extra = cfg.get("extra", {})
    rows = []
    for m in METRICS[task]:
        v = bench.get("metrics", {}).get(m)
        if v is not None:
            rows.append(f"| {m} | {_fmt(v.get('model'))} | {_fmt(v.get('baseline'))} ({v.get('baseline_name', '')}) |")
    in_sample = (
        "in-sample (the training data: these numbers do not measure generalisation)"
        if test == a.train_data
        else "held out"
    )
    dev = device_info(a.device)
    n_scenes = len(extra.get("dataset_scenes", []) or [])
    hw = f"{dev['cpu']} ({dev['cpu_count']} cores), torch {dev['torch']}, {platform.python_version()}, {a.device}"
    text = f"""# {kind}: shipped default weights

Trained by `python scripts/train_default_weights.py {a.train_data} --runs RUNS --preset {a.preset}` (this card is
written by that script).

| | |
|---|---|
| data | `{extra.get("data_dir", a.train_data)}` ({extra.get("dataset_items", "?")} items, {n_scenes} scenes) |
| preset / steps | `{extra.get("preset", a.preset)}` / {extra.get("steps", "?")} |
| wall time | {_fmt(extra.get("wall_s"))} s ({_fmt(extra.get("samples_per_s"))} samples/s) |
| hardware | {hw} |
| weights | fp16 safetensors, sha256 `{cfg.get("sha256", "?")}` |

Offline metrics (`cadgrasp bench models {test} --json`, {in_sample}):

| metric | model | baseline |
|---|---|---|
{chr(10).join(rows) or "| (none measured) | | |"}

Sampler and time per item: `{json.dumps(bench.get("timing", {}))}`
"""
    (default_weights_dir(kind) / "MODEL_CARD.md").write_text(text)


def _fmt(x) -> str:
    return "n/a" if x is None else (f"{x:.3f}" if isinstance(x, float) else str(x))


if __name__ == "__main__":
    main()
