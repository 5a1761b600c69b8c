"""Grasp-data synthesis throughput: validated grasps per hour of wall time on this machine.

Generates ``scenes`` fresh scenes (or copies a dataset folder's scene files), runs the full ``cadgrasp
synth`` job (optimize, simulate, filter; ``workers`` processes) in a temporary dataset folder, and reports
validated grasps per hour, the fraction of candidates kept, why the others were rejected, where the time
went, and the agreement of a second, independent evaluation of every kept grasp.
"""

import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from cadgrasp.bench.device import device_info
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.synth import SynthRequest, synthesize_dataset
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.sim_eval import EvalConfig, evaluate_grasps

_D = SynthRequest()


def bench_synth(
    hand: str = "leap",
    scenes: int = 2,
    objects: str = "random_urdfs",
    density: str = "dense",
    grasps_per_object: int = _D.grasps_per_object,
    batch: int = _D.batch,
    max_rounds: int = _D.max_rounds,
    iterations: int | None = None,
    workers: int = 2,
    device: str = "cpu",
    folder: str | None = None,
    seed: int = 0,
) -> dict:
    """Synthesis throughput; the request defaults are :class:`SynthRequest`'s (``iterations`` None: its own)."""
    synth = _D.synth if iterations is None else replace(_D.synth, iterations=iterations)
    req = SynthRequest(hand, grasps_per_object, seed, batch, max_rounds, synth, _D.validation)
    with tempfile.TemporaryDirectory() as tmp:
        data = DatasetLayout(Path(tmp) / "dataset")
        if folder is None:
            from cadgrasp.data.generate import generate_scenes

            generate_scenes(data.root, density, objects, scenes, seed=seed, split="train")
        else:  # the scene files only: the folder's own grasps and manifests stay untouched
            data.root.mkdir(parents=True)
            for f in DatasetLayout(Path(folder)).scene_files():
                shutil.copy(f, data.root / f.name)
        t0 = time.perf_counter()
        s = synthesize_dataset(data.root, req, device, workers=workers)
        wall = time.perf_counter() - t0
        agree = total = 0
        for name in data.scene_names():
            g = load_grasps(data.grasps(name))
            if len(g):
                recs = evaluate_grasps(load_scene(data.scene(name)), g, EvalConfig()).records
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
