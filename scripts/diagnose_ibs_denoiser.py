"""What an IBS model's denoiser has learnt, sampler aside: noise dataset IBS to time t, predict x0 in one pass,
decode, and compare with the labels.

    python scripts/diagnose_ibs_denoiser.py MODEL DATA [--items 3] [--ibs 4] [--times 0.05 0.2 0.4 0.6 0.8 1.0]

MODEL: a model folder (a run, its ``checkpoint/`` or the shipped ``src/cadgrasp/models/weights/ibs_diffusion``).
At small t, x_t is almost the label, so a model that has learnt anything copies it (IoU near 1); a model that
predicts the marginal occupancy whatever its input (the first shipped model: 14 occupied voxels against ~3,300 at
t = 0.05, ch0 mean at the marginal) has not. One JSON line per t: MSE, IoU, contact F1, predicted and true
occupied voxels, ch0 mean.
"""

import json

import torch
from _ibs_diagnosis import diagnosis_parser, load_model_and_items

from cadgrasp.models.ibs_diffusion import alpha_sigma, log_snr, occupancy_metrics


def main() -> None:
    ap = diagnosis_parser(__doc__)
    ap.add_argument("--times", type=float, nargs="+", default=[0.05, 0.2, 0.4, 0.6, 0.8, 1.0])
    a = ap.parse_args()
    model, x0, cond = load_model_and_items(a)  # the same items as scripts/diagnose_ibs_sampler.py
    truth = model.decode(x0)
    trivial = (x0 + 1).square()  # the all-empty prediction (-1 everywhere)
    print(
        json.dumps(
            {
                "trivial_mse_ch0": round(trivial[:, 0].mean().item(), 4),
                "trivial_mse_ch1": round(trivial[:, 1].mean().item(), 4),
            }
        )
    )
    g = torch.Generator().manual_seed(a.seed)
    with torch.no_grad():
        for t in a.times:
            lam = log_snr(torch.full((len(x0),), t))
            al, si = (v.view(-1, 1, 1, 1, 1) for v in alpha_sigma(lam))
            x_hat = model(al * x0 + si * torch.randn(x0.shape, generator=g), lam, cond)  # preconditioned x0_hat
            pred = model.decode(x_hat)
            m = occupancy_metrics(pred, truth)
            row = {
                "t": t,
                "alpha": round(float(al.flatten()[0]), 4),
                "mse": round((x_hat - x0).square().mean().item(), 4),
                "mse_ch0": round((x_hat - x0)[:, 0].square().mean().item(), 4),
                "mse_ch1": round((x_hat - x0)[:, 1].square().mean().item(), 4),
                "iou": round(m["iou"].mean().item(), 4),
                "f1_other": round(m["f1_other"].mean().item(), 4),
                "f1_thumb": round(m["f1_thumb"].mean().item(), 4),
                "pred_occupied": round(pred.occupancy.flatten(1).sum(1).float().mean().item(), 1),
                "true_occupied": round(truth.occupancy.flatten(1).sum(1).float().mean().item(), 1),
                "ch0_mean": round(x_hat[:, 0].mean().item(), 4),
                "ch0_mean_on_label": round(x_hat[:, 0][truth.occupancy].mean().item(), 4),
            }
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
