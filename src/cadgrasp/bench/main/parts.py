"""The per-scene parts of ``cadgrasp bench main|ablation|runtime``: one scene's rows, seeds and views, simulated,
made here or as a job unit on an executor (``cadgrasp.data.executor``: a Ray cluster), and kept in
``out/parts/<bench>/<scene>.json`` so an interrupted run resumes.

**The unit of work is one scene with all its seeds**: its views are rendered once and shared by every row and
seed (as a local run does), and a part is one scene's file, so resuming works the same whichever executor made
it. A unit (``ScenePartWork``) is a picklable frozen dataclass holding paths and the config only: the worker
loads the scene file and the models itself (from the same weight folders, resolved to absolute paths by the
driver; once per worker process, ``_rows_for``) and returns the scene's per-grasp records. **Only the driver
writes the parts** and assembles the records in the selection's order (density, then scene name), so the run's
JSON does not depend on the order in which scenes finish.

Every random stream is seeded by the bench seed and the scene / view (``main.views``, ``main.rows``), never by
what ran before in the process, and every part is made with ``PART_THREADS`` (one) torch thread, here as on a
worker: torch sums a convolution in another order with another thread count, which moves a grasp in its last
bits and can flip a verdict. So a scene's records (verdicts, scores, energies, chosen IBS) are the same on any
worker and machine of the same CPU kind, and the same as a local run; only the timings differ. On a cluster
give ``--backend gl`` or ``raycast`` rather than ``auto`` when the nodes may differ in having a GL context (each
scene's ``renderer`` says which one drew its views).
"""

import dataclasses
import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadgrasp.atomic import atomic_write_json
from cadgrasp.bench.main.views import render_views, scene_density, select_scenes
from cadgrasp.bench.robustness import JITTER, jittered
from cadgrasp.configs import config_hash, config_to_dict
from cadgrasp.data.executor import Executor, require_cpu_device
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.formats import load_scene
from cadgrasp.sim_eval import EvalConfig, Evaluator, gentle_squeeze, legacy_rules
from cadgrasp.structures import GraspSet
from cadgrasp.threads import torch_threads

MODES = ("protocol", "strict")
PER_VIEW_RULE = "one IBS per view (largest valid Q), best of k particles"
"""The per-view selection of the IBS rows (``main.rows``), in the parts' key: parts made under another rule
(before it: the lowest energy over all valid IBS) are not reused."""

RowFn = Callable[..., Any]
"""``fn(observation, scene, seed, grasps_file) -> main.rows.RowOutput``."""
RowsBuilder = Callable[[str, Any], dict[str, RowFn]]
"""``build(bench, config) -> {row name: RowFn}`` (``main.bench.bench_rows``: loads the models)."""
Progress = Callable[[int, int, str], None]
"""``progress(n_done, n_total, note)``, called by the driver after each scene."""
PART_THREADS = 1
"""Torch threads while a scene's part is made, locally and on a worker (module docstring); the evaluator's own
threads (``MainBenchConfig.workers``) do not change results."""


def _grasp_json(g: GraspSet) -> dict:
    return {
        "T_table_wrist": np.round(g.T_table_wrist[0], 6).tolist(),
        "q": np.round(g.q[0], 6).tolist(),
        "target": None if g.target is None else g.target[0],
        "score": None if g.score is None or not np.isfinite(g.score[0]) else float(g.score[0]),
    }


def scene_part(scene, density: str, grasps_file: Path | None, c, rows: dict[str, RowFn], simulate: bool) -> dict:
    """Every row, seed and view of one scene, simulated: ``{"records": [...], "views": n, "backend": ...}``."""
    views = render_views(scene, density, c.view_count, c.size, c.n_points, c.backend)
    made: list[tuple[dict, GraspSet | None]] = []
    for seed in c.seed_values:
        for v in views:
            for name, fn in rows.items():
                out = fn(v.observation, scene, seed, grasps_file)
                rec = {
                    "row": name,
                    "seed": seed,
                    "density": density,
                    "scene": scene.name,
                    "view": v.view_index,
                    "grasp": bool(len(out.grasps)),
                    "note": out.note,
                    "timings": {k: float(x) for k, x in out.timings.items()},
                    "ibs": out.ibs,
                }
                made.append((rec, out.grasps if len(out.grasps) else None))
    have = [(r, g) for r, g in made if g is not None]
    if simulate and have:
        hand = have[0][1].hand
        allg = GraspSet(
            hand,
            have[0][1].joint_names,
            np.concatenate([g.T_table_wrist for _, g in have]),
            np.concatenate([g.q for _, g in have]),
            target=[g.target[0] if g.target else None for _, g in have],
        )
        for mode in MODES:
            ev = Evaluator(scene, hand, EvalConfig(mode=mode, n_workers=c.workers))
            res = ev.evaluate(allg).records
            for (r, _), gr in zip(have, res):
                r.setdefault("success", {})[mode] = bool(gr.success)
                r.setdefault("reason", {})[mode] = gr.reason
                if mode == "protocol":
                    r["evaluated_target"] = gr.target
            if mode == "protocol":
                for i, ((r, _), gr) in enumerate(zip(have, res)):
                    r["penetration_mm"] = 1000 * max(0.0, -ev.clearance(allg.T_table_wrist[i], allg.q[i]))
                    r["grasp_penetration_mm"] = 1000 * gr.grasp_penetration_m  # the judge's check, on the cover
                    r["self_penetration_mm"] = 1000 * gr.self_penetration_m
        # strict by the rule before the grasp-pose checks, beside today's (the records' "success" keep MODES)
        before = Evaluator(scene, hand, legacy_rules(EvalConfig(mode="strict", n_workers=c.workers)))
        for (r, _), gr in zip(have, before.evaluate(allg).records):
            r["success_strict_before"] = bool(gr.success)
        # robustness figures, strict: under a gentle squeeze, and the share of jittered copies (2 mm, 2 deg) held
        gentle = Evaluator(scene, hand, gentle_squeeze(EvalConfig(mode="strict", n_workers=c.workers)))
        for (r, _), gr in zip(have, gentle.evaluate(allg).records):
            r["success_strict_gentle"] = bool(gr.success)
        strict = Evaluator(scene, hand, EvalConfig(mode="strict", n_workers=c.workers))
        copies = jittered(allg, scene.name)
        held = np.array([gr.success for gr in strict.evaluate(copies).records]).reshape(len(allg), JITTER.n)
        for (r, _), k in zip(have, held.mean(1)):
            r["success_strict_jitter"] = float(k)
    for r, g in have:
        r.update(_grasp_json(g))
    return {"records": [r for r, _ in made], "views": len(views), "backend": views[0].renderer_backend}


_ROWS: dict[tuple, dict[str, RowFn]] = {}
"""This worker process's rows (models loaded) for the one (bench, config) it last ran: a Ray worker runs many
scenes of a job and loads the models once."""


def _rows_for(build: RowsBuilder, bench: str, c) -> dict[str, RowFn]:
    key = (build.__module__, build.__qualname__, bench, config_hash(config_to_dict(c)))
    if key not in _ROWS:
        _ROWS.clear()  # one job's models at a time
        _ROWS[key] = build(bench, c)
    return _ROWS[key]


@dataclass(frozen=True)
class ScenePartWork:
    """One scene's part as a job unit (``work(stem) -> scene_part(...)``), run on a worker (module docstring)."""

    root: Path
    """The dataset folder (absolute: the workers read it by path)."""
    bench: str
    """main, ablation or runtime."""
    config: Any
    """The ``MainBenchConfig``, weight folders absolute, one evaluator thread (a task has one CPU)."""
    simulate: bool
    """Simulate the grasps (not for runtime)."""
    build: RowsBuilder
    """Builds the rows in the worker (a module-level function, pickled by name)."""

    def __call__(self, stem: str) -> dict:
        layout = DatasetLayout(self.root)
        scene = load_scene(layout.scene(stem))
        with torch_threads(PART_THREADS):
            rows = _rows_for(self.build, self.bench, self.config)
            return scene_part(scene, scene_density(scene), layout.find_grasps(stem), self.config, rows, self.simulate)


def _for_workers(c) -> Any:
    """``c`` as a worker needs it: weight folders that exist here as absolute paths (a worker's working
    directory is not the driver's), one evaluator thread unless set."""

    def absolute(w: str) -> str:
        return str(Path(w).resolve()) if w != "default" and Path(w).exists() else w

    return dataclasses.replace(
        c,
        scene_weights=absolute(c.scene_weights),
        wrist_weights=absolute(c.wrist_weights),
        ibs_weights=absolute(c.ibs_weights),
        workers=c.workers or 1,
    )


def _load_part(path: Path | None, key: str) -> dict | None:
    if path is None or not path.is_file():
        return None
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return old if old.get("key") == key else None


def run_scenes(
    bench: str,
    layout: DatasetLayout,
    c,
    row_names: list[str],
    build: RowsBuilder,
    out: Path | None,
    simulate: bool,
    *,
    executor: Executor | None = None,
    progress: Progress | None = None,
    threads: int = PART_THREADS,
) -> tuple[list[dict], dict, list[Path], float]:
    """All scenes of the selection: (records, per-scene info, scene files, wall [s]). Parts are reused from
    ``out/parts/<bench>`` when their key (bench, config, rows, rule, scene file) matches; the others are made
    here (rows built once, only when some scene is to do) or on ``executor``, each written as it comes back.
    ``threads``: torch threads of the parts made here (``PART_THREADS`` but for ``bench runtime``; workers always
    use ``PART_THREADS``)."""
    selected = select_scenes(layout, c.densities, c.scene_count)
    key = config_hash(
        {
            "bench": bench,
            "config": config_to_dict(c),
            "rows": sorted(row_names),
            "simulate": simulate,
            "rule": PER_VIEW_RULE,
        }
    )
    t0 = time.perf_counter()
    order: list[tuple[str, Path, Any]] = [(d, f, s) for d, items in selected.items() for f, s in items]
    parts: dict[str, dict] = {}
    todo: list[tuple[str, Path, Any, str, Path | None]] = []
    for density, f, scene in order:
        part_key = hashlib.sha256((key + hashlib.sha256(f.read_bytes()).hexdigest()).encode()).hexdigest()
        path = None if out is None else out / "parts" / bench / f"{scene.name}.json"
        part = _load_part(path, part_key)
        if part is None:
            todo.append((density, f, scene, part_key, path))
        else:
            parts[f.stem] = part
    n, done = len(order), len(parts)
    if progress is not None:
        progress(done, n, f"{done} resumed" if done else "")

    def keep(stem: str, part_key: str, path: Path | None, made: dict) -> None:
        nonlocal done
        part = {"key": part_key, **made}
        if path is not None:
            atomic_write_json(path, part)
        parts[stem] = part
        done += 1
        if progress is not None:
            progress(done, n, stem)

    if todo and executor is None:
        with torch_threads(threads):
            rows = build(bench, c)
            for density, f, scene, part_key, path in todo:
                made = scene_part(scene, density, layout.find_grasps(f.stem), c, rows, simulate)
                keep(f.stem, part_key, path, made)
    elif todo:
        require_cpu_device(executor, c.device)
        work = ScenePartWork(layout.root.resolve(), bench, _for_workers(c), simulate, build)
        by_stem = {f.stem: (part_key, path) for _, f, _, part_key, path in todo}
        with executor:
            for stem, made in executor.map_unordered(work, list(by_stem)):
                keep(stem, *by_stem[stem], made)
    records, scenes, files = [], {}, []
    for density, f, scene in order:
        part = parts[f.stem]
        files.append(f)
        records += part["records"]
        scenes[scene.name] = {
            "density": density,
            "objects": len(scene.objects),
            "views": part["views"],
            "stored_grasps": layout.find_grasps(f.stem) is not None,
            "renderer": part["backend"],
        }
    return records, scenes, files, time.perf_counter() - t0
