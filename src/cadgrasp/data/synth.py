"""Job ``synth``: validated grasps for every object of every scene of a dataset folder (resumable).

Output ``<root>/grasps/<scene>.npz`` (foundation grasps format: only the validated grasps, with their target,
grasp ``point`` and verdicts as ``extras``) and the job's ``grasps/manifest.json`` (``cadgrasp.job``: config
hash, per-scene input/output hashes and counts, and the totals as ``summary``) and ``grasps/config.json``
(the resolved :class:`SynthRequest`). The job runner (:mod:`cadgrasp.data.jobs`) skips finished scenes and
refuses a folder made with other settings. Round ``r`` of object ``o`` of scene ``s`` is seeded with
``derive_seed(seed, s, o, r)`` (:mod:`cadgrasp.seeds`), so a resumed run writes what an uninterrupted one
would have, whatever scenes it was given.

Per object, rounds of ``batch`` candidates run until ``grasps_per_object`` are validated or
``max_rounds`` rounds are spent; the first ``grasps_per_object`` validated ones are kept (stored). A round is
validated in chunks in candidate order (:meth:`GraspValidator.validate_first`) and stops once the object has
enough: the candidates after that chunk are not simulated (``skipped``), which keeps the same grasps as
validating them all. The manifest counts candidates, skipped, validated (passed every filter) and kept grasps
separately.

A finished folder grows with ``grow=True`` (``cadgrasp synth DIR --grow --grasps-per-object N``): a request
that differs only in more ``grasps_per_object`` or more ``max_rounds`` (:func:`request_grows`) keeps every
finished scene, whose grasps are among those the larger request keeps (its rounds take the validated candidates
in the same order, a prefix), and makes the scenes still to do with it.
"""

import json
import time
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from cadgrasp.data.executor import Executor, ProcessPoolExecutor, SerialExecutor, require_cpu_device
from cadgrasp.data.ibs_check import IBSCheckConfig, IBSChecker
from cadgrasp.data.jobs import JobRunner, Progress, code_version
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import CadGraspError, ConfigError
from cadgrasp.formats import load_scene, save_grasps
from cadgrasp.ibs.grasp_point import grasp_point_from_surface, palm_axis
from cadgrasp.kinematics.registry import DEFAULT_HAND, get_hand
from cadgrasp.seeds import derive_seed
from cadgrasp.sim_eval import legacy_rules
from cadgrasp.structures import GraspSet, Scene
from cadgrasp.synthesis.contact import fingers_to_bits
from cadgrasp.synthesis.scene_sdf import build_scene_pieces
from cadgrasp.synthesis.synthesizer import GraspSynthesizer, SynthConfig
from cadgrasp.synthesis.validate import REJECTIONS, SKIPPED, GraspValidator, Validation, ValidationConfig

JOB_VERSION = 1
"""Bump when the same request would give other grasps (the seed rule of version 1 is today's)."""


@dataclass(frozen=True)
class SynthRequest:
    hand: str = DEFAULT_HAND
    """A registered hand (:func:`cadgrasp.kinematics.list_hands`); a dataset holds one hand's grasps."""
    grasps_per_object: int = 8
    """Validated grasps kept per object (rounds stop once this many passed every filter)."""
    seed: int = 0
    """Run seed; round r of object o of scene s draws from ``derive_seed(seed, s, o, r)``."""
    batch: int = 32
    """Candidates optimized together per round."""
    max_rounds: int = 2
    """Rounds per object at most."""
    synth: SynthConfig = field(default_factory=SynthConfig)
    """The optimizer (energies, step sizes, ``iterations`` per round)."""
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    """The filters a candidate passes to be kept (penetration, pre-grasp clearance, simulated lift)."""
    ibs_check: IBSCheckConfig = field(default_factory=IBSCheckConfig)
    """The last filter, on the kept grasps: their complete-scene IBS passes the force-closure filter
    (:mod:`cadgrasp.data.ibs_check`)."""

    def __post_init__(self) -> None:
        for name in ("grasps_per_object", "batch", "max_rounds"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError("SynthRequest", name, v, "must be an integer >= 1")
        get_hand(self.hand)  # unknown hands fail here, with the list of known ones

    def to_dict(self) -> dict:
        """JSON-ready (tuples as lists), so it compares equal to a manifest's copy."""
        return json.loads(json.dumps(asdict(self)))


SYNTH_PRESETS = {
    "default": SynthRequest(),
    "quick": SynthRequest(grasps_per_object=1, batch=8, max_rounds=1, synth=replace(SynthConfig(), iterations=60)),
}
"""Named requests of ``cadgrasp synth --preset``: ``default`` (the dataset settings) and ``quick`` (a smoke run:
one round of 8 short candidates per object, minutes instead of hours; its grasps are fewer and looser)."""


def rules_before(request: SynthRequest) -> SynthRequest:
    """``request`` as synthesis ran before the judge's grasp-pose rules: no cover self-penetration term, fingers
    closed onto the target through each other, and validation by the strict rule before
    (:func:`cadgrasp.sim_eval.legacy_rules`). ``data/train`` and ``data/test`` were made so before
    ``cadgrasp data repair`` brought them under today's rules."""
    s, v = request.synth, request.validation
    synth = replace(
        s,
        weights=replace(s.weights, self_cover=0.0),
        contact=replace(s.contact, self_penetration_max_m=None, drop_blocked=False),
    )
    return replace(request, synth=synth, validation=replace(v, strict=legacy_rules(v.strict)))


GROWING_FIELDS = ("grasps_per_object", "max_rounds")
"""The request's fields a folder may grow in (:func:`request_grows`)."""

TIMING_KEYS = ("optimize_s", "simulate_s", "ibs_check_s", "cpu_s")
"""The per-scene stats that measure time, not content: they differ between runs that write identical grasps."""


def request_grows(old: dict, new: dict) -> bool:
    """Whether the request ``new`` only grows ``old`` (both as a manifest stores them): every field equal but
    :data:`GROWING_FIELDS`, none of which is smaller. Then each object's kept grasps under ``old`` are among its
    kept grasps under ``new`` (same code): round r validates the same candidates in the same order and keeps a
    longer prefix of those that pass, and a round ``old`` ran, ``new`` runs too."""
    from cadgrasp.configs import config_from_dict

    try:
        a, b = config_from_dict(SynthRequest, old), config_from_dict(SynthRequest, new)
    except CadGraspError:  # a request this version cannot read does not grow into one it can
        return False
    if replace(a, **{k: getattr(b, k) for k in GROWING_FIELDS}) != b:
        return False
    return all(getattr(b, k) >= getattr(a, k) for k in GROWING_FIELDS)


def round_seed(seed: int, scene: str, obj: str, rnd: int) -> int:
    """Seed of one synthesis round: the stream (seed, scene, object, round)."""
    return derive_seed(seed, scene, obj, rnd)


def synthesize_scene(
    scene: Scene, synth: GraspSynthesizer, request: SynthRequest, eval_workers: int | None = None
) -> tuple[GraspSet, dict]:
    """Validated grasps of every object of one scene, and the scene's counts. ``eval_workers`` overrides
    the simulation thread count (results do not depend on it)."""
    cfg = request.synth
    pieces = build_scene_pieces(scene, cfg.object_samples, 0, synth.device, cfg.object_feature_spacing_m)
    val = request.validation.with_eval_workers(eval_workers)
    validator = GraspValidator(scene, request.hand, val)
    checker = IBSChecker(scene, request.hand, request.ibs_check) if request.ibs_check.require else None
    kept: list[GraspSet] = []
    reasons: Counter = Counter()
    stats = {"objects": len(scene.objects), "candidates": 0, "simulated": 0, "kept": 0, "strict_success": 0}
    stats["robust"] = stats["ibs_rejected"] = 0
    t_opt = t_sim = t_ibs = 0.0
    cpu0 = time.process_time()  # CPU seconds of this process, all its threads: not inflated by a busy machine
    names = scene.object_names()
    for o, name in enumerate(names):
        got = 0
        for rnd in range(request.max_rounds):
            res = synth.synthesize(scene, o, request.batch, round_seed(request.seed, scene.name, name, rnd), pieces)
            t_opt += res.seconds
            t0 = time.perf_counter()
            need = request.grasps_per_object - got
            v = validator.validate_first(res.grasps, need, res.contact_mask, request.seed, rnd)
            t_sim += time.perf_counter() - t0
            stats["candidates"] += request.batch
            stats["simulated"] += v.simulated
            reasons.update(r for r in v.reason if r is not None)
            idx = np.flatnonzero(v.keep)[:need]
            if len(idx):
                g = res.grasps.subset(idx)
                g.point = grasp_points(synth, g, pieces.surface_points[o])
                bits = fingers_to_bits(res.contact_mask[idx])
                g.extras = grasp_columns(v, idx, res.terms["total"][idx], bits, np.full(len(idx), rnd), idx)
                if checker is not None:
                    t0 = time.perf_counter()
                    g, dropped = checker.keep(g)
                    t_ibs += time.perf_counter() - t0
                    stats["ibs_rejected"] += dropped
                kept.append(g)
                got += len(g)
            if got >= request.grasps_per_object:
                break
    grasps = concat_grasps(kept, synth)
    stats.update(kept_stats(grasps, names))
    stats["code_version"] = code_version()
    stats["rejected"] = {r: int(reasons.get(r, 0)) for r in REJECTIONS}
    stats["skipped"] = int(reasons.get(SKIPPED, 0))
    stats["optimize_s"], stats["simulate_s"] = round(t_opt, 3), round(t_sim, 3)
    stats["ibs_check_s"] = round(t_ibs, 3)
    stats["cpu_s"] = round(time.process_time() - cpu0, 3)
    return grasps, stats


def grasp_points(synth: GraspSynthesizer, grasps: GraspSet, surface: np.ndarray) -> np.ndarray:
    """(N, 3) grasp points [m, table frame] of grasps on one object: where the palm's axis meets its surface
    samples ``surface`` (M, 3)."""
    c, a = palm_axis(synth.hand, grasps.T_table_wrist, grasps.q)
    return np.stack([grasp_point_from_surface(c[k], a[k], surface) for k in range(len(grasps))]).reshape(-1, 3)


def grasp_columns(
    v: Validation, idx: np.ndarray, energy: np.ndarray, fingers: np.ndarray, rounds: np.ndarray, candidate: np.ndarray
) -> dict[str, np.ndarray]:
    """The stored columns (grasp-file ``extras``) of the validated candidates ``idx`` of ``v``: their verdicts and
    measures, with the energy, active-finger bits (thumb = bit 0), round and candidate index of each (N,)."""
    return {
        "success_protocol": np.ones(len(idx), bool),
        "success_strict": v.strict_success[idx],
        "strict_reason": np.array(v.strict_reason)[idx].astype(str),
        "lift_height_m": np.nan_to_num(v.lift_height_m[idx]),
        "penetration_m": v.penetration_m[idx],
        "pregrasp_clearance_m": v.pregrasp_clearance_m[idx],
        "energy": np.asarray(energy),
        "contact_gap_max_m": np.nanmax(np.abs(v.contact_gap_m[idx]), axis=1),
        "contact_gap_min_m": np.nanmin(v.contact_gap_m[idx], axis=1),
        "perturb_success_protocol": v.perturb_success_protocol[idx],
        "perturb_success_strict": v.perturb_success_strict[idx],
        "robust": v.robust[idx],
        "held": v.strict_held[idx],
        "target_lifted": v.strict_target_lifted[idx],
        "fingers": np.asarray(fingers),
        "round": np.asarray(rounds),
        "candidate": np.asarray(candidate),
    }


def kept_stats(grasps: GraspSet, names: list[str]) -> dict:
    """The per-scene counts of :func:`synthesize_scene` that follow from its kept grasps (the IBS filter's
    ``cadgrasp data ibs-filter`` recomputes them the same way)."""
    ex = grasps.extras or {}
    targets = list(grasps.target or [])
    return {
        "kept": len(grasps),
        "strict_success": int(np.sum(ex.get("success_strict", np.zeros(0, bool)))),
        "robust": int(np.sum(ex.get("robust", np.zeros(0, bool)))),
        "kept_per_object": {n: targets.count(n) for n in names},
        "contact_gap_max_mm": np.round(1000 * np.asarray(ex.get("contact_gap_max_m", [])), 3).tolist(),
    }


def concat_grasps(parts: list[GraspSet], synth: GraspSynthesizer) -> GraspSet:
    """The grasps of ``parts`` (same extras columns) as one set, in order; an empty set of the hand when none."""
    spec = synth.spec
    if not parts:
        return GraspSet(
            spec.name,
            spec.joint_names,
            np.zeros((0, 4, 4)),
            np.zeros((0, spec.num_joints)),
            np.zeros(0),
            [],
            np.zeros((0, 3)),
            {},
        )
    return GraspSet(
        spec.name,
        spec.joint_names,
        np.concatenate([g.T_table_wrist for g in parts]),
        np.concatenate([g.q for g in parts]),
        np.concatenate([g.score for g in parts]),
        [t for g in parts for t in g.target],
        np.concatenate([g.point for g in parts]),
        {k: np.concatenate([g.extras[k] for g in parts]) for k in parts[0].extras},
    )


_SYNTHESIZER: dict[tuple, GraspSynthesizer] = {}
"""This process's synthesizer (one: a worker runs one job's scenes), kept across its scenes."""


def synthesizer_for(request: SynthRequest, device: str) -> GraspSynthesizer:
    """This process's synthesizer of ``request`` on ``device``, made once and kept across scenes."""
    key = (request.hand, repr(request.synth), device)
    if key not in _SYNTHESIZER:
        _SYNTHESIZER.clear()
        _SYNTHESIZER[key] = GraspSynthesizer(request.hand, request.synth, device=device)
    return _SYNTHESIZER[key]


@dataclass(frozen=True)
class SynthWork:
    """The grasps of one scene: ``work(name) -> ([grasp file], stats)`` (picklable, for any executor).
    ``eval_workers`` overrides the simulation thread count (1 in worker processes; results do not depend
    on it)."""

    root: Path
    request: SynthRequest
    device: str = "cpu"
    eval_workers: int | None = None

    def __call__(self, name: str) -> tuple[list[Path], dict]:
        layout = DatasetLayout(self.root)
        synth = synthesizer_for(self.request, self.device)
        grasps, stats = synthesize_scene(load_scene(layout.scene(name)), synth, self.request, self.eval_workers)
        path = layout.grasps(name)
        save_grasps(grasps, path)  # atomic; the driver's manifest lists it once this returns
        return [path], stats


def synthesize_dataset(
    folder: str | Path,
    request: SynthRequest | None = None,
    device: str = "cpu",
    progress: Progress | None = None,
    workers: int = 1,
    overwrite: bool = False,
    executor: Executor | None = None,
    grow: bool = False,
) -> dict:
    """Synthesize and validate grasps for every scene of the dataset ``folder`` into its ``grasps/``;
    returns the totals (also the manifest's summary). ``workers`` > 1 runs scenes in that many processes
    (one torch thread each); ``executor`` (:mod:`cadgrasp.data.executor`, e.g. Ray) runs them there instead.
    The files do not depend on either. The device is recorded, not hashed: it changes speed, not the request.
    ``grow`` accepts a request that only grows the folder's (:func:`request_grows`): finished scenes stay."""
    layout = DatasetLayout(Path(folder))
    request = request or SynthRequest()
    names = layout.scene_names()
    runner = JobRunner(
        layout,
        "synth",
        JOB_VERSION,
        request,
        names,
        inputs=lambda s: [layout.scene(s)],
        overwrite=overwrite,
        progress=progress,
        grows=request_grows,
        grow=grow,
    )
    if isinstance(executor, SerialExecutor):
        executor = None
    if executor is None and workers > 1 and len(runner.todo) > 1:
        executor = ProcessPoolExecutor(workers)
    require_cpu_device(executor, device)
    # one process (serial): the simulation may use every core; in workers, one thread each
    work = SynthWork(layout.root, request, device, None if executor is None else 1)
    try:
        runner.run(work, executor)
    finally:
        _SYNTHESIZER.clear()  # this process's copy (serial runs); workers keep theirs for their next scene
    runner.manifest["device"] = device
    runner.manifest["executor"] = "serial" if executor is None else executor.name
    runner.manifest["torch_threads"] = torch.get_num_threads() if executor is None else executor.threads  # per worker
    summary = runner.finish(synth_totals(runner.stats(), request.hand))
    return {**summary, "out": str(layout.grasps_dir)}


def synth_totals(scenes: dict[str, dict], hand: str) -> dict:
    """The job's totals over per-scene stats (as :func:`synthesize_scene` returns them)."""
    cand = sum(s["candidates"] for s in scenes.values())
    kept = sum(s["kept"] for s in scenes.values())
    rejected: Counter = Counter()
    for s in scenes.values():
        rejected.update(s["rejected"])
    opt = sum(s["optimize_s"] for s in scenes.values())
    sim = sum(s["simulate_s"] for s in scenes.values())
    ibs = sum(s.get("ibs_check_s", 0.0) for s in scenes.values())  # not recorded by the earliest runs
    cpu = opt + sim + ibs
    skipped = sum(s.get("skipped", 0) for s in scenes.values())
    validated = sum(_validated(s) for s in scenes.values())
    tested = cand - skipped
    # CPU seconds proper (not recorded by the earliest runs): the rates above count wall seconds per scene, which a
    # paused or contended worker inflates; these count only the scenes that recorded it
    timed = [s for s in scenes.values() if "cpu_s" in s]
    cpu_proper = sum(s["cpu_s"] for s in timed)
    kept_timed = sum(s["kept"] for s in timed)
    validated_timed = sum(_validated(s) for s in timed)
    return {
        "hand": hand,
        "scenes": len(scenes),
        "objects": sum(s["objects"] for s in scenes.values()),
        "candidates": cand,
        "skipped": skipped,
        "validated": validated,
        "kept": kept,
        "strict_success": sum(s["strict_success"] for s in scenes.values()),
        "robust": sum(s.get("robust", 0) for s in scenes.values()),
        "ibs_rejected": sum(s.get("ibs_rejected", 0) for s in scenes.values()),
        "contact_gap_mm": _median_p90([x for s in scenes.values() for x in s.get("contact_gap_max_mm", [])]),
        "objects_with_a_grasp": sum(sum(v > 0 for v in s["kept_per_object"].values()) for s in scenes.values()),
        "success_fraction": validated / tested if tested else 0.0,
        "rejected": dict(rejected),
        "optimize_s": round(opt, 2),
        "simulate_s": round(sim, 2),
        "ibs_check_s": round(ibs, 2),
        "validated_per_cpu_hour": 3600 * validated / cpu if cpu > 0 else 0.0,
        "kept_per_cpu_hour": 3600 * kept / cpu if cpu > 0 else 0.0,
        "cpu_s": round(cpu_proper, 2),
        "cpu_s_scenes": len(timed),
        "validated_per_process_cpu_hour": 3600 * validated_timed / cpu_proper if cpu_proper > 0 else None,
        "kept_per_process_cpu_hour": 3600 * kept_timed / cpu_proper if cpu_proper > 0 else None,
        "code_versions": sorted({s.get("code_version", "unknown") for s in scenes.values()}),
    }


def _validated(stats: dict) -> int:
    """A scene's validated candidates: every candidate is rejected (with a reason), skipped (its object had
    enough before it) or validated."""
    return stats["candidates"] - sum(stats["rejected"].values()) - stats.get("skipped", 0)


def _median_p90(values: list[float]) -> dict:
    """Median and 90th percentile of the kept grasps' contact gaps [mm] (None when there are none)."""
    if not values:
        return {"median": None, "p90": None}
    return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90))}
