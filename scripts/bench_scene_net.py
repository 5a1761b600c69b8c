"""Speed of the scene network (``cadgrasp.models.scene_net``): forward per view, seed selection, training step.

    python scripts/bench_scene_net.py DATA [--presets ci cpu gpu] [--norms batch group] [--threads 2]
        [--reps 5] [--train-steps 5]

DATA is a dataset folder with views and graspness labels (``docs/datasets.md``). For each preset's model (and
each ``--norms`` variant of it) on the preset's cloud size: parameters, eval forward time per view (batch 1),
``select_seeds`` time, and training samples/s of forward + backward + AdamW step on one batch of the preset's
size (data loading excluded; the trainer's ``samples_per_s`` includes it). Times are the minimum and median
over ``--reps`` runs after one warm-up: on a shared machine the minimum is the figure that reproduces. Prints
one JSON object. ``cpu_min_s`` is the process's CPU time: on a shared, loaded machine, with ``--threads 1``, it
estimates the wall time on an idle core better than the wall time does.
"""

import argparse
import json
import math
import os
import statistics
import time
from dataclasses import replace

import torch

from cadgrasp.models.scene_seeds import select_seeds
from cadgrasp.training.scene_task import TASK


def timed(fn, reps: int) -> dict:
    fn()
    ts, cpu = [], []
    for _ in range(reps):
        t, c = time.perf_counter(), time.process_time()
        fn()
        ts.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    # CPU time of this process: with --threads 1 on a loaded machine it is close to the wall time on an idle core
    return {"min_s": round(min(ts), 4), "median_s": round(statistics.median(ts), 4), "cpu_min_s": round(min(cpu), 4)}


def bench(cfg, n_points: int, preset, batch: dict, args) -> dict:
    """Parameters, forward per view, seed selection and training-step times of one model config."""
    torch.manual_seed(0)
    model = TASK.build_model(cfg)
    row = {"parameters": sum(p.numel() for p in model.parameters()), "points": n_points}
    one = {k: v[:1] for k, v in batch.items()}
    model.eval()
    with torch.no_grad():
        row["forward_per_view"] = timed(lambda: model(one["points"], one["pixel_index"], one["image_hw"][0]), args.reps)
        res = model(one["points"], one["pixel_index"], one["image_hw"][0]).for_view(0)
    row["select_seeds_1024"] = timed(lambda: select_seeds(one["points"][0], res, 1024, 0), args.reps)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=0.0)
    bf16 = preset.precision == "bf16"

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = TASK.loss(model, batch)["loss"]
        opt.zero_grad()
        loss.float().backward()
        opt.step()

    t = timed(step, args.train_steps)
    row["train_step"] = t | {"batch_size": preset.batch_size, "precision": preset.precision}
    row["train_samples_per_s"] = round(preset.batch_size / t["min_s"], 2)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("data")
    ap.add_argument("--presets", nargs="+", default=["ci", "cpu", "gpu"])
    ap.add_argument("--norms", nargs="+", default=["batch"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--train-steps", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    out = {"threads": args.threads, "load_avg_1min": os.getloadavg()[0], "runs": []}
    for name in args.presets:
        model_cfg, data_cfg, preset = TASK.presets[name]
        ds = TASK.build_dataset(args.data, data_cfg, None)
        items = [ds.sample(i % len(ds), 0) for i in range(preset.batch_size)]
        batch = TASK.collate(items)
        for norm in args.norms:
            cfg = replace(model_cfg, norm=norm, groups=math.gcd(model_cfg.groups, model_cfg.width))
            row = {"preset": name, "norm": norm} | bench(cfg, data_cfg.n_points, preset, batch, args)
            out["runs"].append(row)
            print(json.dumps(row), flush=True)
    out["load_avg_1min_end"] = os.getloadavg()[0]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
