"""Generate many scenes into a folder: resumable, atomic, with a manifest.

Layout: ``<out>/<density>_<index:05d>.json`` (one scene file each, written atomically, so a file
that exists is complete) and ``<out>/manifest.json`` (the request, every scene's object ids and
counts, code version). Scene ``k`` uses the seed ``SeedSequence([seed, density, k])``, so a
resumed or partial run produces exactly the files an uninterrupted one would.
"""

import hashlib
import sys
import time
from pathlib import Path

import numpy as np

from cadgrasp.errors import CadGraspError, FormatError
from cadgrasp.formats import load_scene, save_scene
from cadgrasp.formats._io import atomic_write_json, read_json
from cadgrasp.objects import get_object_set
from cadgrasp.scenes.generate import DENSITIES, GENERATOR_VERSION, SceneGenConfig, generate_scene
from cadgrasp.version import __version__

MANIFEST = "manifest.json"


def scene_seed(seed: int, density: str, index: int) -> int:
    code = int(hashlib.sha256(density.encode()).hexdigest()[:8], 16)
    return int(np.random.SeedSequence([seed, code, index]).generate_state(1, dtype=np.uint64)[0] % (2**63))


def generate_scenes(
    out: str | Path,
    density: str,
    objects: str,
    count: int,
    seed: int = 0,
    split: str = "train",
    config: SceneGenConfig | None = None,
    progress: bool = True,
) -> dict:
    """Generate ``count`` scenes (skipping complete ones already there); returns the manifest."""
    if density not in DENSITIES:
        raise CadGraspError(f"unknown density {density!r}; use one of {list(DENSITIES)}")
    if count < 1:
        raise CadGraspError(f"--count must be >= 1, got {count}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    object_set = get_object_set(objects)
    cfg = config or SceneGenConfig()
    request = {
        "density": density,
        "objects": object_set.name,
        "seed": seed,
        "split": split,
        "generator_version": GENERATOR_VERSION,
    }
    manifest_path = out / MANIFEST
    old = read_json(manifest_path, "manifest") if manifest_path.is_file() else None
    if (
        old is not None
        and {k: old["request"].get(k) for k in request} != request
        and any(s.startswith(density) for s in old.get("scenes", {}))
    ):
        raise CadGraspError(
            f"{out} already holds {density} scenes generated with {old['request']}; "
            f"use another --out folder or the same options to resume"
        )
    scenes: dict = dict(old.get("scenes", {})) if old else {}
    t0 = time.perf_counter()
    made = skipped = 0
    from tqdm import tqdm

    bar = tqdm(range(count), desc=f"{density} scenes", unit="scene", disable=not progress, file=sys.stderr)
    for k in bar:
        name = f"{density}_{k:05d}"
        path = out / f"{name}.json"
        if path.is_file():
            try:
                sc = load_scene(path)
                scenes[name] = {"file": path.name, "objects": len(sc.objects), "object_ids": sc.meta.get("object_ids")}
                skipped += 1
                continue
            except FormatError:
                pass  # unreadable: regenerate
        sc = generate_scene(object_set, density, scene_seed(seed, density, k), split, name=name, config=cfg)
        save_scene(sc, path)
        scenes[name] = {"file": path.name, "objects": len(sc.objects), "object_ids": sc.meta["object_ids"]}
        made += 1
        if made % 20 == 0:
            _write_manifest(manifest_path, request, scenes, cfg)
    manifest = _write_manifest(manifest_path, request, scenes, cfg)
    manifest["this_run"] = {"generated": made, "skipped": skipped, "wall_s": time.perf_counter() - t0}
    return manifest


def _write_manifest(path: Path, request: dict, scenes: dict, cfg: SceneGenConfig) -> dict:
    from dataclasses import asdict

    counts = [v["objects"] for v in scenes.values()]
    manifest = {
        "format": "cadgrasp.scene_set",
        "version": 1,
        "cadgrasp_version": __version__,
        "request": request,
        "config": asdict(cfg),
        "n_scenes": len(scenes),
        "object_count_histogram": {str(c): counts.count(c) for c in sorted(set(counts))},
        "scenes": dict(sorted(scenes.items())),
    }
    atomic_write_json(path, manifest)
    return manifest
