"""Quality and time of the IBS samplers of a trained model on dataset IBS: fast (few steps) vs ancestral (50).

    python scripts/eval_ibs_samplers.py RUN DATA [--items 4] [--ibs 4] [--fast-steps 2 4 8] [--threads 2]

For each sampler: mean voxel IoU of the surface and exact-voxel F1 of the other-finger / thumb contacts
against the labels, seconds per IBS, and the IoU of each fast sample with the ancestral one drawn from the
same initial noise. Prints one JSON object.
"""

import argparse
import json
import time

import torch

from cadgrasp.data.datasets import IBSGridConfig, IBSGridDataset
from cadgrasp.models.ibs_diffusion import IBSDiffusion, occupancy_metrics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("data")
    ap.add_argument("--items", type=int, default=4)
    ap.add_argument("--ibs", type=int, default=4, help="IBS per item")
    ap.add_argument("--fast-steps", type=int, nargs="+", default=[2, 4, 8])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    model = IBSDiffusion.from_pretrained(a.run)
    ds = IBSGridDataset(a.data, IBSGridConfig(ibs_per_item=a.ibs, seed=a.seed))
    items = [ds.sample(i % len(ds), epoch=1000 + i) for i in range(a.items)]
    target = torch.cat([it["target"] for it in items])
    cond = torch.cat([it["condition"] for it in items])
    truth = model.decode(target)
    runs = [("ancestral", 50)] + [("fast", k) for k in a.fast_steps]
    out, samples = {"model": a.run, "ibs": len(target), "threads": a.threads}, {}
    for sampler, steps in runs:
        t = time.perf_counter()
        x = model.sample(cond, sampler, steps, torch.Generator().manual_seed(a.seed))
        dt = (time.perf_counter() - t) / len(target)
        samples[(sampler, steps)] = x
        m = {k: round(v.mean().item(), 4) for k, v in occupancy_metrics(model.decode(x), truth).items()}
        out[f"{sampler}_{steps}"] = m | {"s_per_ibs": round(dt, 3)}
    ref = model.decode(samples[("ancestral", 50)])
    for k in a.fast_steps:
        agree = occupancy_metrics(model.decode(samples[("fast", k)]), ref)["iou"].mean().item()
        out[f"fast_{k}"]["iou_with_ancestral"] = round(agree, 4)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
