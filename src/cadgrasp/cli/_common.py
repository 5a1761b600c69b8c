"""Helpers shared by subcommands."""

import argparse
import json
import sys

from cadgrasp.errors import CadGraspError


def add_json_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one machine-readable JSON object")


def print_json(obj: object) -> None:
    json.dump(obj, sys.stdout, indent=2)
    sys.stdout.write("\n")


def check_device(device: str) -> str:
    """The torch device string, or a clear error when CUDA is asked for and missing."""
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise CadGraspError(f"--device {device}: no CUDA device is available to torch here; use --device cpu")
    if not (device == "cpu" or device.startswith("cuda")):
        raise CadGraspError(f"--device {device!r}: use cpu or cuda[:N]")
    return device
