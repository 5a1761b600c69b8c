"""What an IBS model's samplers produce against the labels: occupied and contact voxel counts, IoU and contact F1
per sampler setting, on a few dataset items.

    python scripts/diagnose_ibs_sampler.py MODEL DATA [--items 3] [--ibs 4] [--threads 1]

Runs the fast sampler at its config (and 10 steps) and the official 50-step ancestral sampler on the same
conditions and noise seed; one JSON line each. A model whose samples hold a small fraction of the label's
occupied voxels, or more contact than occupied voxels, has not learnt to generate yet, whatever its denoiser
does at low noise (``scripts/diagnose_ibs_denoiser.py``).
"""

import argparse
import json
import time

import torch

from cadgrasp.data.datasets import IBSGridConfig, IBSGridDataset
from cadgrasp.models.ibs_diffusion import IBSDiffusion, occupancy_metrics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("data")
    ap.add_argument("--items", type=int, default=3)
    ap.add_argument("--ibs", type=int, default=4, help="IBS per item")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    model = IBSDiffusion.from_pretrained(a.model).eval()
    ds = IBSGridDataset(a.data, IBSGridConfig(ibs_per_item=a.ibs, seed=a.seed))
    items = [ds.sample(i * max(1, len(ds) // a.items) % len(ds), epoch=1000 + i) for i in range(a.items)]
    x0 = torch.cat([it["target"] for it in items])
    cond = torch.cat([it["condition"] for it in items])
    truth = model.decode(x0)

    def count(v: torch.Tensor) -> float:
        return round(v.flatten(1).sum(1).float().mean().item(), 1)

    print(
        json.dumps(
            {
                "ibs": len(x0),
                "true_occupied": count(truth.occupancy),
                "true_other": count(truth.other),
                "true_thumb": count(truth.thumb),
            }
        ),
        flush=True,
    )
    for sampler, steps in (("fast", None), ("fast", 10), ("ancestral", 50)):
        t0 = time.perf_counter()
        x = model.sample(cond, sampler, steps=steps, generator=torch.Generator().manual_seed(a.seed))
        pred = model.decode(x)
        m = occupancy_metrics(pred, truth)
        row = {
            "sampler": sampler,
            "steps": steps or model.config.fast_steps,
            "iou": round(m["iou"].mean().item(), 4),
            "f1_other": round(m["f1_other"].mean().item(), 4),
            "f1_thumb": round(m["f1_thumb"].mean().item(), 4),
            "occupied": count(pred.occupancy),
            "other": count(pred.other),
            "thumb": count(pred.thumb),
            "s_per_ibs": round((time.perf_counter() - t0) / len(x0), 3),
        }
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
