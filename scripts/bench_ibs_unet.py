"""Time the IBS model on CPU: UNet training steps and forwards per width / norm / precision, and one-IBS sampling.

    python scripts/bench_ibs_unet.py unet --widths 32 16 8 --norms group batch none --batch 8 --threads 2
    python scripts/bench_ibs_unet.py sample --width 8 --norm group --threads 2 [--weights RUN]

Precision "fp32" = float32, contiguous; "fp32cl" = float32 in channels_last_3d (the samplers' CPU layout); "bf16" =
bf16 autocast with channels_last_3d weights and inputs (the layout in which the issue measured GroupNorm). Each
line is one JSON object with the wall time, the process CPU time divided by the thread count (what an idle machine
would give when threads scale) and the load average (the machine is shared: compare rows of one run only).
"""

import argparse
import json
import os
import time

import torch

from cadgrasp.models.ibs_diffusion import IBSDiffusion, IBSDiffusionConfig
from cadgrasp.models.ibs_unet import IBSUNet


def timed(fn, repeats: int, threads: int) -> dict:
    fn()  # warm-up (allocations, oneDNN primitive creation)
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(repeats):
        fn()
    wall, cpu = (time.perf_counter() - w0) / repeats, (time.process_time() - c0) / repeats
    return {"wall_s": round(wall, 4), "cpu_per_thread_s": round(cpu / threads, 4), "load": os.getloadavg()[0]}


def bench_unet(C: int, norm: str, prec: str, a: argparse.Namespace) -> dict:
    R = a.resolution
    fmt = torch.channels_last_3d if prec in ("bf16", "fp32cl") else torch.contiguous_format
    net = IBSUNet(R, C, norm).to(memory_format=fmt)

    def inputs(B: int) -> tuple:
        x = torch.randn(B, 2, R, R, R).contiguous(memory_format=fmt)
        c = (torch.rand(B, 1, R, R, R) < 0.05).float().contiguous(memory_format=fmt)
        return x, torch.randn(B), c

    x, lam, c = inputs(a.batch)
    xi, li, ci = inputs(a.infer_batch)

    def train_step() -> None:
        with torch.autocast("cpu", torch.bfloat16, enabled=prec == "bf16"):
            loss = net(x, lam, c).float().square().mean()
        loss.backward()
        net.zero_grad(set_to_none=True)

    @torch.no_grad()
    def infer() -> None:
        with torch.autocast("cpu", torch.bfloat16, enabled=prec == "bf16"):
            net(xi, li, ci)

    row = {
        "width": C,
        "norm": norm,
        "precision": prec,
        "params_M": round(sum(p.numel() for p in net.parameters()) / 1e6, 3),
    }
    if not a.no_train:
        net.train()
        t = timed(train_step, a.repeats, a.threads)
        row |= {f"train_step_{k}": v for k, v in t.items()} | {"batch": a.batch}
        row["train_samples_per_s"] = round(a.batch / t["wall_s"], 2)
    net.eval()
    row |= {f"forward_{k}": v for k, v in timed(infer, a.repeats, a.threads).items()} | {"infer_batch": a.infer_batch}
    return row


def bench_sample(a: argparse.Namespace) -> None:
    if a.weights:
        model = IBSDiffusion.from_pretrained(a.weights)
    else:
        model = IBSDiffusion(IBSDiffusionConfig(resolution=a.resolution, base_channels=a.width, norm=a.norm))
    R = model.config.resolution
    cond = (torch.rand(a.infer_batch, 1, R, R, R, generator=torch.Generator().manual_seed(0)) < 0.03).float()
    for sampler, steps in (("fast", a.fast_steps), ("ancestral", 50)):
        t = timed(
            lambda s=sampler, k=steps: model.sample(cond, s, k, torch.Generator().manual_seed(1)), a.repeats, a.threads
        )
        n = sum(p.numel() for p in model.parameters())
        row = {
            "sampler": sampler,
            "steps": steps or model.config.fast_steps,
            "ibs": a.infer_batch,
            "width": model.config.base_channels,
        }
        print(json.dumps(row | {"norm": model.config.norm, "params_M": round(n / 1e6, 3)} | t), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["unet", "sample"])
    ap.add_argument("--widths", type=int, nargs="+", default=[32, 16, 8])
    ap.add_argument("--norms", nargs="+", default=["group", "batch", "none"])
    ap.add_argument("--precisions", nargs="+", default=["fp32", "bf16"])
    ap.add_argument("--width", type=int, default=8)
    ap.add_argument("--norm", default="group")
    ap.add_argument("--weights", default=None, help="a model folder for `sample` (else a fresh model)")
    ap.add_argument("--fast-steps", type=int, default=None)
    ap.add_argument("--resolution", type=int, default=40)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--infer-batch", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--no-train", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    if a.what == "sample":
        bench_sample(a)
        return
    for C in a.widths:
        for norm in a.norms:
            for prec in a.precisions:
                print(json.dumps(bench_unet(C, norm, prec, a)), flush=True)


if __name__ == "__main__":
    main()
