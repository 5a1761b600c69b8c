"""``cadgrasp data repair DIR``: bring a folder synthesized under the judge's rules before its grasp-pose checks
(penetration at the grasp pose, fingers through each other) under today's rules, keeping what it can.

Each finished scene's stored grasps are validated again with today's :class:`ValidationConfig` (its strict mode
fails ``self_collision`` and ``grasp_penetration``, its simulation lets fingers collide). A grasp that passes is
kept as it is. One that fails is refined (:meth:`GraspSynthesizer.refine`: a short descent from its pose with
the cover's self-penetration term, its active fingers then closed onto the target without pushing into other
fingers) and validated again; it is kept when it passes and its IBS passes the force-closure filter. The rest are
dropped. Stored grasps took 9 CPU-hours to find for ``data/test``; most fail today's rule only by an idle finger
crossing a working one, which the refinement moves, in about a second per grasp.

The job's config becomes the request with today's validation and synthesizer (so ``cadgrasp synth DIR --grow``
continues the folder under today's rules); the request it was made with stays under ``earlier_configs``, and
each scene's entry names it and the repair (``repair``: counts, CPU seconds). Files are written atomically, a
scene's grasp file before its entry, the manifest after each scene; rerun as it is after an interruption (repaired
scenes are skipped, and a repaired file repairs to itself).
"""

import contextlib
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from cadgrasp.configs import config_to_dict
from cadgrasp.data.executor import Executor, ProcessPoolExecutor
from cadgrasp.data.ibs_check import IBSChecker
from cadgrasp.data.jobs import code_version, file_sha256
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.synth import (
    JOB_VERSION,
    SynthRequest,
    concat_grasps,
    grasp_columns,
    grasp_points,
    kept_stats,
    synth_totals,
    synthesizer_for,
)
from cadgrasp.errors import CadGraspError
from cadgrasp.formats import load_grasps, load_scene, save_grasps
from cadgrasp.formats.manifest import (
    config_from_dict,
    config_sha256,
    load_job_manifest,
    save_job_config,
    save_job_manifest,
)
from cadgrasp.structures import GraspSet
from cadgrasp.synthesis.contact import fingers_from_bits, fingers_to_bits
from cadgrasp.synthesis.scene_sdf import build_scene_pieces
from cadgrasp.synthesis.synthesizer import GraspSynthesizer, RefineConfig, SynthConfig
from cadgrasp.synthesis.validate import GraspValidator, ValidationConfig


@dataclass(frozen=True)
class RepairConfig:
    refine: RefineConfig = field(default_factory=RefineConfig)
    """The refinement of a grasp that fails today's rules (60 steps, self-penetration weight 1,000; chosen on four
    ``data/train`` scenes against 100 steps at 10,000: 44 against 37 % of the stored grasps kept, docs/data.md)."""
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    """Today's filters (the judge's grasp-pose rules in strict mode)."""
    synth: SynthConfig = field(default_factory=SynthConfig)
    """The synthesizer the repaired folder's request names, for the scenes ``synth --grow`` adds later; the
    refinement uses its contact phase and sampling settings."""


def repaired_request(old: SynthRequest, cfg: RepairConfig) -> SynthRequest:
    """The request a repaired folder records: ``old`` with today's validation and synthesizer."""
    return replace(old, validation=cfg.validation, synth=cfg.synth)


def repair_grasps(
    scene, grasps: GraspSet, request: SynthRequest, cfg: RepairConfig, synth: GraspSynthesizer, eval_workers=None
) -> tuple[GraspSet, dict]:
    """One scene's stored ``grasps`` under today's rules (see the module doc), and the repair's counts."""
    cpu0 = time.process_time()
    val = cfg.validation.with_eval_workers(eval_workers)
    n = len(grasps)
    stats = {"stored": n, "kept_as_is": 0, "refined_kept": 0, "ibs_rejected": 0, "rejected": {}}
    if n == 0:
        stats["cpu_s"] = round(time.process_time() - cpu0, 3)
        return grasps, stats
    validator = GraspValidator(scene, request.hand, val)
    ex = grasps.extras or {}
    for k in ("fingers", "round", "candidate", "energy"):
        if k not in ex:
            raise CadGraspError(f"scene {scene.name!r}: its stored grasps have no {k!r} column (made by synth)")
    fingers = fingers_from_bits(ex["fingers"], synth.n_fingers)
    v0 = validator.validate(grasps, fingers, request.seed)
    fail = np.flatnonzero(~v0.keep)
    pieces = build_scene_pieces(scene, synth.cfg.object_samples, 0, synth.device, synth.cfg.object_feature_spacing_m)
    refined = grasps.subset(fail)
    if len(fail):
        refined, _, active = synth.refine(scene, refined, fingers[fail], cfg.refine, pieces)
        refined.extras["fingers"] = fingers_to_bits(active)
        v1 = validator.validate(refined, active, request.seed)
    names = scene.object_names()
    cols = lambda v, idx, src: grasp_columns(  # noqa: E731
        v,
        idx,
        src.extras["energy"][idx],
        src.extras["fingers"][idx],
        src.extras["round"][idx],
        src.extras["candidate"][idx],
    )
    parts = []
    ok0 = np.flatnonzero(v0.keep)
    if len(ok0):
        g = grasps.subset(ok0)
        g.extras = {**g.extras, **cols(v0, ok0, grasps), "repaired": np.zeros(len(ok0), bool)}
        parts.append(g)
    if len(fail):
        ok1 = np.flatnonzero(v1.keep)
        stats["rejected"] = dict(Counter(r for r in v1.reason if r is not None))
        if len(ok1):
            g = refined.subset(ok1)
            g.extras = {**g.extras, **cols(v1, ok1, refined), "repaired": np.ones(len(ok1), bool)}
            for o, name in enumerate(names):
                on = np.flatnonzero(np.asarray(g.target) == name)
                if len(on):
                    g.point[on] = grasp_points(synth, g.subset(on), pieces.surface_points[o])
            if request.ibs_check.require:
                g, stats["ibs_rejected"] = IBSChecker(scene, request.hand, request.ibs_check).keep(g)
            parts.append(g)
    stats["kept_as_is"] = len(ok0)
    stats["refined_kept"] = sum(len(p) for p in parts) - len(ok0)
    out = _in_stored_order(parts, grasps, synth)
    stats["cpu_s"] = round(time.process_time() - cpu0, 3)
    return out, stats


def _in_stored_order(parts: list[GraspSet], like: GraspSet, synth: GraspSynthesizer) -> GraspSet:
    """The kept grasps of ``parts`` as one set, ordered as they were stored (by object, round, candidate)."""
    g = concat_grasps(parts, synth)
    if not len(g):
        return g
    names = list(dict.fromkeys(like.target))  # objects in stored order
    obj = np.array([names.index(t) for t in g.target])
    return g.subset(np.lexsort((g.extras["candidate"], g.extras["round"], obj)))


@dataclass(frozen=True)
class RepairWork:
    """One scene's repair: ``work(name) -> (grasps, repair stats)`` (picklable, for any executor)."""

    root: Path
    request: SynthRequest
    config: RepairConfig
    eval_workers: int | None = None

    def __call__(self, name: str) -> tuple[GraspSet, dict]:
        layout = DatasetLayout(self.root)
        synth = synthesizer_for(repaired_request(self.request, self.config), "cpu")
        scene = load_scene(layout.scene(name))
        return repair_grasps(
            scene, load_grasps(layout.grasps(name)), self.request, self.config, synth, self.eval_workers
        )


def repair_dataset(
    folder: str | Path,
    config: RepairConfig | None = None,
    progress=None,
    workers: int = 1,
    executor: Executor | None = None,
) -> dict:
    """Repair every finished scene of a dataset folder (see the module doc); returns {"scenes", "before",
    "after", "kept_as_is", "refined_kept", "rejected", "cpu_s"} over the scenes repaired by this call and before."""
    cfg = config or RepairConfig()
    layout = DatasetLayout(Path(folder))
    path = layout.manifest("synth")
    if not path.is_file():
        raise CadGraspError(f"{path} not found: {folder} has no synthesized grasps (run `cadgrasp synth DIR` first)")
    man = load_job_manifest(path, "synth")
    repair_sha = config_sha256("repair", 1, cfg)
    if "repair" in man and man["repair"]["config_sha256"] != repair_sha:
        raise CadGraspError(
            f"{folder} was repaired with other repair settings ({man['repair']['config_sha256'][:12]}); "
            "repair it with the same ones, or resynthesize it"
        )
    made_with = man["repair"]["made_with"] if "repair" in man else man["config_sha256"]
    old_cfg = man["earlier_configs"][made_with]["config"] if "repair" in man else man["config"]
    old = config_from_dict(SynthRequest, old_cfg, str(path))
    new = repaired_request(old, cfg)
    if "repair" not in man:
        earlier = dict(man.get("earlier_configs", {}))
        earlier[made_with] = {"job_version": man["job_version"], "config": man["config"]}
        man["earlier_configs"] = earlier
        man["repair"] = {"config_sha256": repair_sha, "config": config_to_dict(cfg), "made_with": made_with}
    done = [s for s, e in man["scenes"].items() if e.get("status") == "done"]
    todo = [s for s in done if "repair" not in man["scenes"][s]]
    if executor is None and workers > 1 and len(todo) > 1:
        executor = ProcessPoolExecutor(workers)
    work = RepairWork(layout.root, old, cfg, None if executor is None else 1)
    with executor if executor is not None else contextlib.nullcontext():
        results = executor.map_unordered(work, todo) if executor is not None else ((s, work(s)) for s in todo)
        for k, (name, (grasps, rstats)) in enumerate(results):
            entry = man["scenes"][name]
            gf = layout.grasps(name)
            save_grasps(grasps, gf)
            scene_names = list(entry["stats"]["kept_per_object"])
            entry["stats"] = {**entry["stats"], **kept_stats(grasps, scene_names)}
            entry["stats"]["code_version"] = code_version()
            entry.setdefault("config_sha256", made_with)
            entry["repair"] = rstats
            entry["outputs"] = {layout.relative(gf): file_sha256(gf)}
            save_job_manifest(path, man)
            if progress is not None:
                progress(k + 1, len(todo), name)
    totals = _repair_totals(man, done)
    if all("repair" in man["scenes"][s] for s in done):
        man["config"] = config_to_dict(new)
        man["config_sha256"] = config_sha256("synth", JOB_VERSION, new)
        man["summary"] = synth_totals({s: man["scenes"][s]["stats"] for s in done}, new.hand)
        man["summary"]["repair"] = totals
        save_job_config(layout.config("synth"), "synth", JOB_VERSION, new)
        save_job_manifest(path, man)
    return totals


def _repair_totals(man: dict, done: list[str]) -> dict:
    reps = [man["scenes"][s]["repair"] for s in done if "repair" in man["scenes"][s]]
    rejected: Counter = Counter()
    for r in reps:
        rejected.update(r["rejected"])
    before = sum(r["stored"] for r in reps)
    after = sum(r["kept_as_is"] + r["refined_kept"] for r in reps)
    return {
        "scenes": len(reps),
        "scenes_done": len(done),
        "before": before,
        "after": after,
        "kept_as_is": sum(r["kept_as_is"] for r in reps),
        "refined_kept": sum(r["refined_kept"] for r in reps),
        "ibs_rejected": sum(r["ibs_rejected"] for r in reps),
        "rejected": dict(rejected),
        "cpu_s": round(sum(r["cpu_s"] for r in reps), 1),
    }
