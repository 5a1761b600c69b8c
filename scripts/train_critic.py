"""Train the grasp critic on a folder's attempts, measure it on the hold-out scenes, ship it only when it wins.

usage: python scripts/train_critic.py DATA --run RUN [--preset cpu] [--steps N] [--init MODEL] [--device cpu]
       [--set key=value ...] [--ship]

1. ``cadgrasp train critic DATA --preset PRESET --out RUN`` (resumable: rerun the same command after an
   interruption; ``--init`` fine-tunes from a model folder or ``grasp_critic``, the shipped one);
2. ``cadgrasp bench critic DATA --model RUN`` on the preset's hold-out scenes (objects the critic never saw), and the
   same for the shipped critic when there is one;
3. with ``--ship``: copies RUN's model into ``src/cadgrasp/models/weights/grasp_critic/`` with a model card (data,
   steps, hardware, wall time, the hold-out figures beside stage 2's energy ranking) when its choices among the
   particles beat the shipped critic's on the hold-out (the mean over the IBS sources of the strict success of its
   picks); otherwise says so and ships nothing.

``--set`` overrides one setting (``model.dropout=0.3``, ``data.rank_weight=2``, ``weight_decay=0.05``).
"""

import argparse
import ast
import json
import platform
import shutil
import time
from pathlib import Path

import torch

from cadgrasp.bench.critic_bench import CriticBenchConfig, bench_critic
from cadgrasp.bench.device import device_info
from cadgrasp.models.pretrained import MissingWeightsError, default_weights_dir, read_model_config
from cadgrasp.training import get_task, train
from cadgrasp.training.trainer import resolve_preset


def pick_score(report: dict) -> float:
    """The mean over sources of the strict success of the critic's pick among each IBS's particles."""
    return sum(v["selection"]["critic"]["strict"] for v in report["sources"].values()) / len(report["sources"])


def card(run: Path, report: dict, summary: dict, cmd: str, shipped_before: dict | None) -> str:
    rows = []
    for src, v in report["sources"].items():
        s = v["selection"]
        rows.append(
            f"| {src} | {v['attempts']} | {v['auc_strict']:.3f} | {v['auc_energy']:.3f} | {v['brier']:.3f} | "
            f"{v['ece']:.3f} | {s['energy']['strict']:.1%} | **{s['critic']['strict']:.1%}** | "
            f"{s['random']['strict']:.1%} | {s['best_of_k']['strict']:.1%} |"
        )
    before = (
        "none (the first shipped critic)"
        if shipped_before is None
        else f"{pick_score(shipped_before):.1%} mean strict success of its picks on the same hold-out"
    )
    meta = read_model_config(run)
    n_scenes = len(meta["extra"].get("dataset_scenes") or [])
    return f"""# grasp_critic: shipped default weights

Trained and written by:

```
{cmd}
```

| | |
|---|---|
| data | `{report["config"]["dataset"]}`: {summary["dataset_items"]} IBS x sources ({n_scenes} scenes) \
of simulated stage-2 attempts (`cadgrasp data attempts`), hold-out `{report["config"]["split"]}` left out |
| training task | `critic` |
| preset / steps | `{summary["preset"]}` / {summary["steps"]} |
| wall time | {summary["wall_s"]:.0f} s ({summary["wall_s"] / 3600 * torch.get_num_threads():.2f} CPU-hours at \
{torch.get_num_threads()} threads) |
| hardware | {device_info("cpu")["cpu"]}, torch {torch.__version__}, {platform.python_version()} |
| weights | fp32 safetensors, sha256 `{meta["sha256"]}` |
| the critic it replaced | {before} |

Hold-out figures (`cadgrasp bench critic {report["config"]["dataset"]} --model default`): the \
{report["config"]["scenes"]} hold-out scenes, whose objects no training scene holds. Per IBS the critic chooses \
among stage 2's particles; "lowest energy" is stage 2's own rule, "best of k" an oracle (a particle that passes \
exists).

| source | attempts | AUC | AUC of -energy | Brier | ECE | lowest energy | critic | random | best of k |
|---|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

Time (`cadgrasp bench critic`, one thread): cloud crop, features and network \
{
        ", ".join(
            f"{v:.1f} ms per candidate for {k.removeprefix('batch_')} at once"
            for k, v in report["ms_per_candidate_end_to_end"].items()
        )
    }. The wall time above is the training steps; building the features of \
the attempts before them is not counted.
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", type=Path)
    ap.add_argument("--run", type=Path, required=True)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--init", default=None)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--ship", action="store_true")
    a = ap.parse_args()
    overrides = {}
    for kv in a.set:
        k, v = kv.split("=", 1)
        try:
            overrides[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            overrides[k] = v
    task = get_task("critic")
    _, data_cfg, _ = resolve_preset(task, a.preset, a.steps, overrides)
    t0 = time.time()
    summary = train(task, a.data, a.preset, a.run, steps=a.steps, device=a.device, resume=True,
                    overrides=overrides, init=a.init)  # fmt: skip
    summary["wall_s"] = summary.get("wall_s", time.time() - t0)
    bench = CriticBenchConfig(model=str(a.run), split=data_cfg.holdout or "splits/object_disjoint.json")
    report = bench_critic(a.data, bench, a.device)
    (a.run / "holdout.json").write_text(json.dumps(report, indent=1))
    try:
        shipped = bench_critic(a.data, CriticBenchConfig(model="default", split=bench.split), a.device)
    except MissingWeightsError:
        shipped = None
    new = pick_score(report)
    old = None if shipped is None else pick_score(shipped)
    energy = sum(v["selection"]["energy"]["strict"] for v in report["sources"].values()) / len(report["sources"])
    print(f"hold-out, mean strict success of the pick: critic {new:.1%}, shipped {old}, lowest energy {energy:.1%}")
    if not a.ship:
        return
    if old is not None and new <= old:
        print("not shipped: it does not beat the shipped critic on the hold-out")
        return
    dest = default_weights_dir("grasp_critic")
    dest.mkdir(parents=True, exist_ok=True)
    for f in ("model.safetensors", "config.json"):
        shutil.copy(a.run / f, dest / f)
    cmd = "python scripts/train_critic.py " + " ".join(
        [str(a.data), "--run", str(a.run), "--preset", a.preset]
        + (["--steps", str(a.steps)] if a.steps else [])
        + (["--init", a.init] if a.init else [])
        + (["--set", *a.set] if a.set else [])
        + ["--ship"]
    )
    (dest / "MODEL_CARD.md").write_text(card(a.run, report, summary, cmd, shipped))
    print(f"shipped to {dest}")


if __name__ == "__main__":
    main()
