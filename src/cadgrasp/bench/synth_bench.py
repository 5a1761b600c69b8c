"""Grasp-data synthesis throughput: validated grasps per hour of wall time on this machine.

Generates ``num_scenes`` fresh scenes (or copies a dataset folder's scene files), runs the full ``cadgrasp
synth`` job (optimize, simulate, filter; ``workers`` processes) in a temporary dataset folder, and reports
validated grasps per hour, the fraction of candidates kept, why the others were rejected, where the time
went, and the agreement of a second, independent evaluation of every kept grasp.
"""

import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from cadgrasp.bench.device import device_info
from cadgrasp.bench.inputs import dataset_layout
from cadgrasp.data.generate import GenerateConfig, generate_scenes
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.synth import SynthRequest, synthesize_dataset
from cadgrasp.errors import ConfigError
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.sim_eval import EvalConfig, evaluate_grasps


@dataclass(frozen=True)
class SynthBenchConfig:
    """Settings of ``cadgrasp bench synth``: the ``cadgrasp synth`` job (``request``, the same defaults) on
    ``num_scenes`` fresh scenes (``generate``) or on the scenes of a dataset folder."""

    request: SynthRequest = field(default_factory=SynthRequest)
    """The synthesis job: hand, grasps per object, batch, rounds, optimizer, validation."""
    num_scenes: int = 2
    """Fresh scenes generated when no dataset folder is given."""
    generate: GenerateConfig = field(default_factory=lambda: GenerateConfig(objects="random_urdfs"))
    """Object set, density and seed of the fresh scenes."""
    workers: int = 2
    """Worker processes of the job (scenes in parallel)."""
    device: str = "cpu"
    """Torch device of the optimizer (``cpu`` or ``cuda[:N]``)."""

    def __post_init__(self) -> None:
        for name in ("num_scenes", "workers"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError("SynthBenchConfig", name, v, "must be an integer >= 1")


def bench_synth(config: SynthBenchConfig | None = None, folder: str | Path | None = None) -> dict:
    """Synthesis throughput of ``config.request`` on fresh scenes, or on the scene files of ``folder``."""
    c = config or SynthBenchConfig()
    req, gen, workers, device = c.request, c.generate, c.workers, c.device
    source = None if folder is None else dataset_layout(folder)
    if source is not None:  # a file that is no scene fails here, named, before any work
        for f in source.scene_files():
            load_scene(f)
    with tempfile.TemporaryDirectory() as tmp:
        data = DatasetLayout(Path(tmp) / "dataset")
        if folder is None:
            generate_scenes(data.root, gen.density, gen.objects, c.num_scenes, seed=gen.seed, split=gen.split)
        else:  # the scene files only: the folder's own grasps and manifests stay untouched
            data.root.mkdir(parents=True)
            for f in source.scene_files():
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
            "hand": req.hand,
            "scenes": s["scenes"],
            "dataset": None if folder is None else str(folder),
            "objects": gen.objects if folder is None else None,
            "density": gen.density if folder is None else None,
            "grasps_per_object": req.grasps_per_object,
            "batch": req.batch,
            "max_rounds": req.max_rounds,
            "iterations": req.synth.iterations,
            "seed": req.seed,
            "workers": workers,
        },
        "device": device_info(device),
        "wall_s": wall,
        "candidates": s["candidates"],
        "skipped": s.get("skipped", 0),
        "validated": s["validated"],
        "kept": s["kept"],
        "strict_success": s["strict_success"],
        "success_fraction": s["success_fraction"],
        "rejected": s["rejected"],
        "validated_per_hour": 3600 * s["validated"] / wall if wall > 0 else 0.0,
        "kept_per_hour": 3600 * s["kept"] / wall if wall > 0 else 0.0,
        "candidates_per_hour": 3600 * s["candidates"] / wall if wall > 0 else 0.0,
        "optimize_s_total": s["optimize_s"],
        "simulate_s_total": s["simulate_s"],
        "ibs_check_s_total": s["ibs_check_s"],
        "cpu_s_total": s["cpu_s"],
        "kept_per_process_cpu_hour": s["kept_per_process_cpu_hour"],
        "reevaluation_agreement": agree / total if total else float("nan"),
        "reevaluated": total,
        "objects_total": s["objects"],
        "mean_validated_per_object": s["kept"] / max(1, s["objects"]),
        "objects_with_a_grasp": s["objects_with_a_grasp"],
    }
