"""Oracle benchmark of stage 2: ground-truth IBS of held-out successful grasps -> optimize -> simulate.

For every grasp of ``DIR/grasps/<scene>.npz`` that the evaluator confirms (protocol mode), its IBS is
computed from the complete scene geometry (with the grasp's own hand), the grasp is thrown away, the
optimizer (with ``--hand``, so Allegro runs on LEAP IBS, as the paper's cross-embodiment setting) starts
from the IBS alone, and the result is evaluated in protocol and strict mode. Reported: success rates,
hand-scene penetration at the final grasp pose (exact signed distances), time per grasp, and the same for
the ablations: one contact class (no thumb / other-finger decomposition), no grasp ranking (k = 1), no
penetration term. When the IBS come from grasps of the optimized hand, ``recovery`` also says how far the
results lie from the thrown-away grasps (wrist, fingertips), from the labelled IBS and from IBS that
determine the grasps (``cadgrasp.optimize.recovery``): the first measures how much the IBS pins a grasp,
the second the optimizer's convergence.

As the official pipeline, which makes no grasp from an IBS that fails the force-closure filter (fewer
than ``min_kept`` contact voxels in clusters that pass the friction-cone test), such IBS are skipped and
counted (``invalid_ibs=True`` optimizes them too).
"""

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cadgrasp.bench.device import device_info
from cadgrasp.data.ibs_labels import grasp_file
from cadgrasp.data.render import scene_files
from cadgrasp.errors import CadGraspError
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.ibs import IBSLabeler, force_closure_score
from cadgrasp.optimize import EnergyWeights, IBSGraspOptimizer, OptimizerConfig, prepare_inputs
from cadgrasp.optimize.recovery import determined_inputs, recovery_errors
from cadgrasp.sim_eval import EvalConfig, Evaluator
from cadgrasp.structures import GraspSet, Scene, SparseIBS


def _penetration(scene, grasps) -> list[float]:
    """Deepest hand-scene penetration [m] of each grasp at its grasp pose (exact signed distances)."""
    ev = Evaluator(scene, grasps.hand, EvalConfig())
    return [max(0.0, -ev.clearance(grasps.T_table_wrist[i], grasps.q[i])) for i in range(len(grasps))]


def _pen_stats(pen: np.ndarray) -> dict:
    return {
        "mean": float(pen.mean() * 1000),
        "median": float(np.median(pen) * 1000),
        "max": float(pen.max() * 1000),
        "fraction_over_2mm": float(np.mean(pen > 0.002)),
    }


@dataclass
class _Case:
    scene: Scene
    ibs: SparseIBS
    cloud: np.ndarray
    """(N, 3) complete-scene points near the grasp, table frame [m]."""
    kept: np.ndarray
    """Other-finger contact voxels that pass the force-closure filter."""
    reference_penetration_m: float
    grasp: GraspSet
    """The thrown-away grasp (one)."""


def _cases(folder: Path, max_grasps: int | None, invalid_ibs: bool) -> tuple[list[_Case], int]:
    cases = []
    skipped = 0  # IBS that fail the force-closure filter
    for f in scene_files(folder):
        gf = grasp_file(folder, f.stem)
        if gf is None:
            continue
        scene, grasps = load_scene(f), load_grasps(gf)
        ok = [r.success for r in Evaluator(scene, grasps.hand, EvalConfig()).evaluate(grasps).records]
        grasps = grasps.subset(np.flatnonzero(ok))
        if not len(grasps):
            continue
        lab = IBSLabeler(scene, grasps.hand)
        ref = _penetration(scene, grasps)
        for k, ibs in enumerate(lab.label(grasps)):
            cloud = lab.scene_points.scene_set(ibs.T_table_ibs[:2, 3])
            fc = force_closure_score(ibs, cloud)
            if not (fc.valid or invalid_ibs):
                skipped += 1
                continue
            cases.append(_Case(scene, ibs, cloud, fc.kept_other, ref[k], grasps.subset([k])))
            if max_grasps and len(cases) >= max_grasps:
                return cases, skipped
    return cases, skipped


def _evaluate(cases: list[_Case], grasps: GraspSet) -> dict[str, list]:
    out = {"protocol": [], "strict": [], "penetration_m": []}
    for i, c in enumerate(cases):
        g = grasps.subset([i])
        for mode in ("protocol", "strict"):
            out[mode].append(Evaluator(c.scene, g.hand, EvalConfig(mode=mode)).evaluate(g).records[0].success)
        out["penetration_m"].extend(_penetration(c.scene, g))
    return out


def _inputs(cases: list[_Case], device: str):
    return prepare_inputs([c.ibs for c in cases], [c.cloud for c in cases], [c.kept for c in cases], device=device)


def _run_variant(hand: str, cfg: OptimizerConfig, cases: list[_Case], device: str) -> tuple[dict, GraspSet]:
    opt = IBSGraspOptimizer(hand, cfg, device)
    inp = _inputs(cases, device)
    targets = [c.ibs.target for c in cases]
    t0 = time.perf_counter()
    res = opt.optimize(inp, targets)
    batch_s = time.perf_counter() - t0
    one = opt.optimize(_inputs(cases[:1], device), targets[:1])
    out = _evaluate(cases, res.grasps)
    summary = {
        "success_protocol": float(np.mean(out["protocol"])),
        "success_strict": float(np.mean(out["strict"])),
        "penetration_mm": _pen_stats(np.array(out["penetration_m"])),
        "seconds_per_grasp_batched": batch_s / len(cases),
        "seconds_single_ibs": one.seconds,
        "mean_final_energy": float(np.mean(res.energy)),
    }
    return summary, res.grasps


def _recovery(hand: str, cfg: OptimizerConfig, cases: list[_Case], labelled: GraspSet, device: str) -> dict:
    refs = [c.grasp for c in cases]
    if refs[0].hand != hand:
        return {"skipped": f"the IBS come from {refs[0].hand} grasps; recovery compares grasps of one hand"}
    ref = GraspSet(
        hand,
        refs[0].joint_names,
        np.concatenate([g.T_table_wrist for g in refs]),
        np.concatenate([g.q for g in refs]),
    )
    opt = IBSGraspOptimizer(hand, cfg, device)
    T_table_ibs = np.stack([c.ibs.T_table_ibs for c in cases])
    det = opt.optimize(determined_inputs(opt, ref, T_table_ibs), [c.ibs.target for c in cases])
    out = _evaluate(cases, det.grasps)
    return {
        "labelled_ibs": recovery_errors(ref, labelled).summary(),
        "determined_ibs": recovery_errors(ref, det.grasps).summary()
        | {"success_protocol": float(np.mean(out["protocol"])), "success_strict": float(np.mean(out["strict"]))},
    }


def bench_oracle(
    hand: str,
    scenes: str | Path,
    particles: int = 5,
    iterations: int = 100,
    ablations: bool = True,
    max_grasps: int | None = None,
    device: str = "cpu",
    recovery: bool = True,
    invalid_ibs: bool = False,
) -> dict:
    cases, skipped = _cases(Path(scenes), max_grasps, invalid_ibs)
    if not cases:
        why = f" ({skipped} whose IBS fail the force-closure filter; --invalid-ibs includes them)" if skipped else ""
        raise CadGraspError(
            f"no simulator-confirmed grasps under {scenes}/grasps{why}; make a set with "
            "`python scripts/make_oracle_set.py DIR` (or synthesize one)"
        )
    base = OptimizerConfig(iterations=iterations, particles=particles)
    variants = {"full": base}
    if ablations:
        variants["no_decomposition"] = dataclasses.replace(base, decomposition=False)
        variants["no_ranking_k1"] = dataclasses.replace(base, particles=1)
        variants["no_penetration"] = dataclasses.replace(base, weights=EnergyWeights(penetration=0.0))
    runs = {name: _run_variant(hand, cfg, cases, device) for name, cfg in variants.items()}
    results = {name: r[0] for name, r in runs.items()}
    return {
        "benchmark": "oracle",
        "config": {
            "hand": hand,
            "ibs_hand": load_grasps(grasp_file(Path(scenes), cases[0].scene.name)).hand,
            "scenes": str(scenes),
            "grasps": len(cases),
            "invalid_ibs": "included" if invalid_ibs else f"{skipped} skipped",
            "particles": particles,
            "iterations": iterations,
            "device": device,
            "ibs": "ground truth (complete scene geometry)",
        },
        "device": device_info(device),
        "reference_penetration_mm": _pen_stats(np.array([c.reference_penetration_m for c in cases])),
        "results": results,
        "recovery": _recovery(hand, base, cases, runs["full"][1], device) if recovery else None,
    }
