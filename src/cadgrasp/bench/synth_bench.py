"""Grasp-data synthesis throughput: validated grasps per hour of wall time on this machine.

Generates ``scenes`` fresh scenes (or uses a folder), runs the full ``cadgrasp synth`` job (optimize,
simulate, filter; ``workers`` processes) into a temporary folder, and reports validated grasps per hour,
the fraction of candidates kept, why the others were rejected, where the time went, and the agreement
of a second, independent evaluation of every kept grasp.
"""

import tempfile
import time
from pathlib import Path

from cadgrasp.bench.device import device_info
from cadgrasp.data.synth import SynthRequest, synthesize_dataset
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.sim_eval import EvalConfig, evaluate_grasps
from cadgrasp.synthesis.synthesizer import SynthConfig


def bench_synth(
    hand: str = "leap",
    scenes: int = 2,
    objects: str = "random_urdfs",
    density: str = "dense",
    grasps_per_object: int = 8,
    batch: int = 32,
    max_rounds: int = 1,
    iterations: int | None = None,
    workers: int = 2,
    device: str = "cpu",
    folder: str | None = None,
    seed: int = 0,
) -> dict:
    synth = SynthConfig() if iterations is None else SynthConfig(iterations=iterations)
    req = SynthRequest(hand, grasps_per_object, seed, batch, max_rounds, synth)
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(folder) if folder else Path(tmp) / "scenes"
        if folder is None:
            from cadgrasp.data.generate import generate_scenes

            generate_scenes(src, density, objects, scenes, seed=seed, split="train", progress=False)
        t0 = time.perf_counter()
        s = synthesize_dataset(src, req, device, out=Path(tmp) / "grasps", progress=False, workers=workers)
        wall = time.perf_counter() - t0
        agree = total = 0
        for f in sorted((Path(tmp) / "grasps").glob("*.npz")):
            g = load_grasps(f)
            if len(g):
                recs = evaluate_grasps(load_scene(src / f"{f.stem}.json"), g, EvalConfig()).records
                agree += sum(r.success for r in recs)
                total += len(recs)
    return {
        "benchmark": "synth",
        "config": {
            "hand": hand,
            "scenes": s["scenes"],
            "objects": objects if folder is None else folder,
            "density": density,
            "grasps_per_object": grasps_per_object,
            "batch": batch,
            "max_rounds": max_rounds,
            "iterations": synth.iterations,
            "workers": workers,
        },
        "device": device_info(device),
        "wall_s": wall,
        "candidates": s["candidates"],
        "validated": s["validated"],
        "kept": s["kept"],
        "strict_success": s["strict_success"],
        "success_fraction": s["success_fraction"],
        "rejected": s["rejected"],
        "validated_per_hour": 3600 * s["validated"] / wall if wall > 0 else 0.0,
        "candidates_per_hour": 3600 * s["candidates"] / wall if wall > 0 else 0.0,
        "optimize_s_total": s["optimize_s"],
        "simulate_s_total": s["simulate_s"],
        "reevaluation_agreement": agree / total if total else float("nan"),
        "reevaluated": total,
        "objects_total": s["objects"],
        "mean_validated_per_object": s["kept"] / max(1, s["objects"]),
        "objects_with_a_grasp": s["objects_with_a_grasp"],
    }
