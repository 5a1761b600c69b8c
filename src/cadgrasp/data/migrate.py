"""Migrate a dataset folder's older manifests; scene and grasp files are not touched.

- pre-job-runner manifests (``cadgrasp.scene_set`` v1, ``cadgrasp.grasp_dataset`` v1) become job manifests
  (``cadgrasp.job`` v1) with their ``config.json``;
- the single generate job of a folder (root ``manifest.json`` / ``config.json``, job ``generate``) becomes the
  generate job of its density (``generate-<density>.manifest.json`` / ``.config.json``, job
  ``generate-<density>``: one job per density, so densities can share a folder). Its config and per-scene
  entries are copied; the config hash is recomputed because it covers the job name.

``python -m cadgrasp.data.migrate DIR``. The generate manifest keeps job version 1 (the seed rule the scenes
were made with), so ``cadgrasp scenes generate`` refuses to add scenes made by today's rule to that folder;
synthesis's seed rule is unchanged, so the migrated synth manifest resumes under today's code.
"""

import sys
from dataclasses import fields
from pathlib import Path

from cadgrasp.data.generate import GenerateConfig
from cadgrasp.data.jobs import code_version, file_sha256
from cadgrasp.data.layout import LEGACY_GENERATE, DatasetLayout, generate_job
from cadgrasp.data.synth import JOB_VERSION as SYNTH_VERSION
from cadgrasp.data.synth import SynthRequest, synth_totals
from cadgrasp.errors import FormatError
from cadgrasp.formats._io import read_json
from cadgrasp.formats.manifest import (
    config_from_dict,
    load_job_manifest,
    new_manifest,
    save_job_config,
    save_job_manifest,
)
from cadgrasp.scenes.generate import SceneGenConfig


def _migrate_generate(layout: DatasetLayout, old: dict) -> None:
    req = old["request"]
    scene_cfg = config_from_dict(SceneGenConfig, old["config"], "scene_set config")
    cfg = GenerateConfig(req["density"], req["objects"], req["seed"], req["split"], req["generator_version"], scene_cfg)
    job = generate_job(cfg.density)
    m = new_manifest(job, 1, cfg, code_version())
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
    save_job_manifest(layout.manifest(job), m)
    save_job_config(layout.config(job), job, 1, cfg)
    _remove_legacy(layout)


def _migrate_single_generate(layout: DatasetLayout, old: dict) -> None:
    """Job ``generate`` (root manifest.json) -> job ``generate-<density>``; same config, scenes and summary."""
    old = load_job_manifest(layout.manifest(LEGACY_GENERATE), LEGACY_GENERATE)
    cfg = config_from_dict(GenerateConfig, old["config"], "generate manifest config")
    job = generate_job(cfg.density)
    m = new_manifest(job, old["job_version"], cfg, old.get("written_by", code_version()))
    m["scenes"], m["summary"] = old["scenes"], old.get("summary", {})
    m["migrated_from"] = {
        "format": old["format"],
        "job": LEGACY_GENERATE,
        "config_sha256": old["config_sha256"],
        "migrated_by": code_version(),
        **({"earlier": old["migrated_from"]} if "migrated_from" in old else {}),
    }
    save_job_manifest(layout.manifest(job), m)
    save_job_config(layout.config(job), job, old["job_version"], cfg)
    _remove_legacy(layout)


def _remove_legacy(layout: DatasetLayout) -> None:
    """Drop the root manifest.json / config.json once the per-density files are written (atomically)."""
    for p in (layout.manifest(LEGACY_GENERATE), layout.config(LEGACY_GENERATE)):
        p.unlink(missing_ok=True)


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
        (LEGACY_GENERATE, "cadgrasp.scene_set", _migrate_generate),
        (LEGACY_GENERATE, "cadgrasp.job", _migrate_single_generate),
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
        done.append(f"{job} ({fmt})")
    return done


if __name__ == "__main__":
    for d in sys.argv[1:] or ["data/train_small"]:
        print(d, migrate_dataset(d) or "nothing to migrate")
