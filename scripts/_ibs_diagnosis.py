"""What the two IBS diagnosis scripts share: their common flags and the dataset items they both read, so that
``diagnose_ibs_sampler.py`` and ``diagnose_ibs_denoiser.py`` look at the same IBS."""

import argparse

import torch

from cadgrasp.data.datasets import IBSGridConfig, IBSGridDataset
from cadgrasp.models.ibs_diffusion import IBSDiffusion


def diagnosis_parser(doc: str | None) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("data")
    ap.add_argument("--items", type=int, default=3)
    ap.add_argument("--ibs", type=int, default=4, help="IBS per item")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    return ap


def load_model_and_items(a: argparse.Namespace) -> tuple[IBSDiffusion, torch.Tensor, torch.Tensor]:
    """The model (eval mode) and ``a.items`` items spread over the dataset: targets (B, 2, R, R, R) and conditions
    (B, 1, R, R, R), B = items x IBS per item. Sets torch's threads to ``a.threads``."""
    torch.set_num_threads(a.threads)
    model = IBSDiffusion.from_pretrained(a.model).eval()
    ds = IBSGridDataset(a.data, IBSGridConfig(ibs_per_item=a.ibs, seed=a.seed))
    items = [ds.sample(i * max(1, len(ds) // a.items) % len(ds), epoch=1000 + i) for i in range(a.items)]
    return model, torch.cat([it["target"] for it in items]), torch.cat([it["condition"] for it in items])
