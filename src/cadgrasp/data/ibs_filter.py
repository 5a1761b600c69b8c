"""``cadgrasp data ibs-filter DIR``: apply synthesis's IBS force-closure filter (:mod:`cadgrasp.data.ibs_check`) to a
folder synthesized before it, so that it holds what a run with the filter writes and resumes under today's request."""

from dataclasses import replace
from pathlib import Path

from cadgrasp.data.ibs_check import IBSCheckConfig, IBSChecker
from cadgrasp.data.jobs import file_sha256
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.synth import JOB_VERSION, SynthRequest, kept_stats, synth_totals
from cadgrasp.errors import CadGraspError
from cadgrasp.formats import load_grasps, load_scene, save_grasps
from cadgrasp.formats.manifest import (
    config_from_dict,
    config_sha256,
    config_to_dict,
    load_job_manifest,
    save_job_config,
    save_job_manifest,
)


def filter_dataset(folder: str | Path, config: IBSCheckConfig | None = None, progress=None) -> dict:
    """Apply the IBS filter to a dataset folder synthesized without it: each finished scene's grasp file keeps
    the grasps whose IBS passes (with their ``ibs_fc_score``), its manifest entry's counts follow, and the job's
    config becomes the request with the filter, so ``cadgrasp synth DIR`` resumes the folder with it. Files are
    written atomically, the manifest last; an interrupted run is rerun as it is (a filtered file filters to
    itself). Returns {"scenes", "before", "after", "ibs_rejected"}."""
    cfg = config or IBSCheckConfig()
    if not cfg.require:
        raise CadGraspError("filter_dataset needs IBSCheckConfig(require=True): it is what the filter applies")
    layout = DatasetLayout(Path(folder))
    path = layout.manifest("synth")
    if not path.is_file():
        raise CadGraspError(f"{path} not found: {folder} has no synthesized grasps (run `cadgrasp synth DIR` first)")
    man = load_job_manifest(path, "synth")
    old_cfg = dict(man["config"])
    if old_cfg.get("ibs_check", {}).get("require"):
        raise CadGraspError(f"{folder} was synthesized with the IBS filter already; nothing to do")
    old_cfg.pop("ibs_check", None)
    request = replace(config_from_dict(SynthRequest, old_cfg, str(path)), ibs_check=cfg)
    before = after = 0
    done = [s for s, e in man["scenes"].items() if e.get("status") == "done"]
    for k, name in enumerate(done):
        entry = man["scenes"][name]
        gf = layout.grasps(name)
        grasps = load_grasps(gf)
        scene = load_scene(layout.scene(name))
        n_stored = int(entry["stats"]["kept"])  # before the filter (an earlier interrupted run may have filtered gf)
        grasps, _ = IBSChecker(scene, grasps.hand, cfg).keep(grasps)
        save_grasps(grasps, gf)
        stats = {**entry["stats"], **kept_stats(grasps, scene.object_names())}
        stats["ibs_rejected"] = n_stored - len(grasps)
        entry["stats"] = stats
        entry["outputs"] = {layout.relative(gf): file_sha256(gf)}
        before, after = before + n_stored, after + len(grasps)
        if progress is not None:
            progress(k + 1, len(done), name)
    man["config"] = config_to_dict(request)
    man["config_sha256"] = config_sha256("synth", JOB_VERSION, request)
    man["summary"] = synth_totals({s: man["scenes"][s]["stats"] for s in done}, request.hand)
    save_job_config(layout.config("synth"), "synth", JOB_VERSION, request)
    save_job_manifest(path, man)
    return {"scenes": len(done), "before": before, "after": after, "ibs_rejected": before - after}
