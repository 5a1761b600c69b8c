"""What an IBS model's samplers produce against the labels: occupied and contact voxel counts, IoU and contact F1
per sampler setting, on a few dataset items.

    python scripts/diagnose_ibs_sampler.py MODEL DATA [--items 3] [--ibs 4] [--threads 1]

Runs the fast sampler at its config (and 10 steps) and the official 50-step ancestral sampler on the same
conditions and noise seed; one JSON line each. A model whose samples hold a small fraction of the label's
occupied voxels, or more contact than occupied voxels, has not learnt to generate yet, whatever its denoiser
does at low noise (``scripts/diagnose_ibs_denoiser.py``).
"""

import json
import time

import torch
from _ibs_diagnosis import diagnosis_parser, load_model_and_items

from cadgrasp.models.ibs_diffusion import occupancy_metrics


def main() -> None:
    a = diagnosis_parser(__doc__).parse_args()
    model, x0, cond = load_model_and_items(a)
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
