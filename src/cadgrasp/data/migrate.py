"""Migrate a dataset folder's pre-job-runner manifests (``cadgrasp.scene_set`` v1, ``cadgrasp.grasp_dataset``
v1) to job manifests (``cadgrasp.job`` v1) with their ``config.json``; scene and grasp files are not touched.

``python -m cadgrasp.data.migrate DIR``. The generate manifest keeps job version 1 (the seed rule the scenes
were made with), so ``cadgrasp scenes generate`` refuses to add scenes made by today's rule to that folder;
synthesis's seed rule is unchanged, so the migrated synth manifest resumes under today's code.
"""

import sys
from dataclasses import fields
from pathlib import Path

from cadgrasp.data.generate import GenerateConfig
from cadgrasp.data.jobs import code_version, file_sha256
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.synth import JOB_VERSION as SYNTH_VERSION
from cadgrasp.data.synth import SynthRequest, synth_totals
from cadgrasp.errors import FormatError
from cadgrasp.formats._io import read_json
from cadgrasp.formats.manifest import config_from_dict, new_manifest, save_job_config, save_job_manifest
from cadgrasp.scenes.generate import SceneGenConfig


def _migrate_generate(layout: DatasetLayout, old: dict) -> None:
    req = old["request"]
    scene_cfg = config_from_dict(SceneGenConfig, old["config"], "scene_set config")
    cfg = GenerateConfig(req["density"], req["objects"], req["seed"], req["split"], req["generator_version"], scene_cfg)
    m = new_manifest("generate", 1, cfg, code_version())
    for name, e in old["scenes"].items():
        p = layout.root / e["file"]
        m["scenes"][name] = {
            "status": "done",
            "inputs": {},
            "outputs": {layout.relative(p): file_sha256(p)},
            "stats": {"objects": e["objects"], "object_ids": e["object_ids"]},
        }
    m["summary"] = {"n_scenes": old["n_scenes"], "object_count_histogram": old["object_count_histogram"]}
    m["migrated_from"] = {"format": old["format"], "version": old["version"], "written_by": old.get("cadgrasp_version")}
    save_job_manifest(layout.manifest("generate"), m)
    save_job_config(layout.config("generate"), "generate", 1, cfg)


def _migrate_synth(layout: DatasetLayout, old: dict) -> None:
    known = {f.name for f in fields(SynthRequest)}
    req = config_from_dict(SynthRequest, {k: v for k, v in old["request"].items() if k in known}, "request")
    m = new_manifest("synth", SYNTH_VERSION, req, code_version())
    for name, stats in old["scenes"].items():
        out, src = layout.grasps(name), layout.scene(name)
        m["scenes"][name] = {
            "status": "done",
            "inputs": {layout.relative(src): file_sha256(src)},
            "outputs": {layout.relative(out): file_sha256(out)},
            "stats": stats,
        }
    m["summary"] = synth_totals(old["scenes"], req.hand)
    m["device"] = old.get("device")
    m["migrated_from"] = {"format": old["format"], "version": old["version"], "written_by": old.get("written_by")}
    save_job_manifest(layout.manifest("synth"), m)
    save_job_config(layout.config("synth"), "synth", SYNTH_VERSION, req)


def migrate_dataset(root: str | Path) -> list[str]:
    """Migrate every old manifest of the dataset ``root``; returns the jobs migrated."""
    layout = DatasetLayout(Path(root))
    done = []
    for job, fmt, fn in (
        ("generate", "cadgrasp.scene_set", _migrate_generate),
        ("synth", "cadgrasp.grasp_dataset", _migrate_synth),
    ):
        path = layout.manifest(job)
        if not path.is_file():
            continue
        old = read_json(path, f"{job} manifest")
        if old.get("format") != fmt:
            continue
        if old.get("version") != 1:
            raise FormatError(f"{path}: {fmt} version {old.get('version')!r}; only version 1 can be migrated")
        fn(layout, old)
        done.append(job)
    return done


if __name__ == "__main__":
    for d in sys.argv[1:] or ["data/train_small"]:
        print(d, migrate_dataset(d) or "nothing to migrate")
