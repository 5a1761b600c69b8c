"""``cadgrasp bench main|ablation|runtime``: the paper's tables (1, 3 and the runtime table) on our test scenes.

Protocol (``docs/benchmark.md``):

* **Scenes**: the scene files of a dataset folder (default ``data/test``, object-disjoint from training), per
  density (dense / random / loose; ``main.views.scene_density``). ``--quick``: the first ``quick_scenes`` of
  each density and ``quick_views`` view each.
* **Views**: ``views_per_scene`` fixed views per scene (poses and cloud draws seeded by the scene name, the same
  for every method and seed; ``main.views.render_views``).
* **Seeds**: ``seeds`` runs (seeds ``seed``, ``seed + 1``, ...) of every stochastic part (seed FPS start, wrist
  and IBS noise, stage-2 draws and start, the oracle's IBS subset); the views stay.
* **Grasps**: each row makes at most one grasp per view and seed (``main.rows``; the official protocol: one grasp
  per view; a view without a grasp is not counted, its count is reported as ``views_without_grasp``). The IBS
  rows optimize one IBS per view: the valid candidate with the largest force-closure score, the best of its k
  particles by stage-2 energy (``main.rows.choose_ibs``; each record's ``ibs`` says which).
* **Simulation**: every grasp in the MuJoCo evaluator (``cadgrasp.sim_eval``) in ``protocol`` mode (as
  published: any object lifted) and ``strict`` mode (the target lifted and held, objects collide, gravity on).
* **Success rate** = successes / grasps, pooled over the scenes and seeds of a density;
  ``std_over_seeds`` = the standard deviation of the per-seed rates (None with one seed). The official
  formula (mean over scenes of the per-scene rate) is ``scene_mean_success_rate``.

``bench_main`` writes ``results.<density>.<mode>.<row>`` = ``{"success_rate", "n_grasps", "std_over_seeds",
"n_success", "per_seed", "scene_mean_success_rate", "views", "views_without_grasp", "note"}``; with an ``out``
folder it also writes per-scene and per-grasp JSON, the tables as Markdown, the penetration-depth histogram and
the thumb-joint histograms. Per-scene parts are kept under ``out/parts/<bench>/`` so an interrupted run resumes.
The parts are made here or, one scene (all its seeds) per task, on an executor (``--ray``: ``main.parts``), with
the same results.
"""

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from cadgrasp.bench.device import device_info
from cadgrasp.bench.inputs import dataset_layout
from cadgrasp.bench.main.parts import MODES, PART_THREADS, Progress, RowFn, run_scenes
from cadgrasp.bench.main.parts import PER_VIEW_RULE as PER_VIEW_RULE  # its documented place (docs/benchmark.md)
from cadgrasp.bench.main.report import PAPER, code_version, data_version
from cadgrasp.bench.main.rows import ROWS, CADGraspRow, LearnedModels, OneStageRow, OracleRow
from cadgrasp.configs import config_to_dict
from cadgrasp.data.executor import Executor
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import ConfigError
from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.kinematics.registry import DEFAULT_HAND
from cadgrasp.pipeline import PipelineConfig
from cadgrasp.predict import model_info
from cadgrasp.predict.model import DEFAULT_WEIGHTS_NOTE
from cadgrasp.scenes.generate import DENSITIES
from cadgrasp.sim_eval import eval_settings
from cadgrasp.stage1.learned import LearnedStage1Config

ABLATIONS = ("full", "no_ibs_ranking", "no_grasp_ranking_k1", "no_decomposition")
"""Rows of ``bench ablation`` (the paper's Table 3 switches, one at a time)."""
STAGE_KEYS = ("scene_network", "wrist_sampling", "ibs_generation", "ibs_ranking", "optimization", "critic", "total")


@dataclass(frozen=True)
class MainBenchConfig:
    """Settings of ``cadgrasp bench main|ablation|runtime`` (module docstring)."""

    hand: str = DEFAULT_HAND
    """Hand of stage 2 and of the simulation (``allegro``: zero-shot from the LEAP-trained models)."""
    rows: tuple[str, ...] = ROWS
    """Methods to run (main): cadgrasp, one_stage, oracle."""
    densities: tuple[str, ...] = ("dense", "random", "loose")
    """Scene densities to run (scene files' meta.density)."""
    scenes_per_density: int | None = None
    """At most this many scenes per density, in name order (None: all)."""
    views_per_scene: int = 2
    """Fixed seeded views rendered per scene."""
    quick: bool = False
    """A small subset: ``quick_scenes`` scenes per density, ``quick_views`` views each."""
    quick_scenes: int = 2
    """Scenes per density with ``quick``."""
    quick_views: int = 1
    """Views per scene with ``quick``."""
    seeds: int = 3
    """Runs with seeds seed, seed + 1, ... (mean and spread over them)."""
    seed: int = 0
    """First seed."""
    size: tuple[int, int] = (640, 480)
    """Rendered image size (width, height) [px] (the dataset's render size)."""
    backend: str = "auto"
    """Renderer backend: gl, raycast or auto."""
    n_points: int = 40_000
    """Points of each observation (drawn with replacement, as the official 40,000; each model sees at most
    its training size)."""
    scene_weights: str = "default"
    """Scene network: a run folder or ``default`` (the shipped weights)."""
    wrist_weights: str = "default"
    """Wrist diffusion: a run folder or ``default``."""
    ibs_weights: str = "default"
    """IBS diffusion: a run folder or ``default``."""
    one_stage_hand: str = DEFAULT_HAND
    """Hand the wrist model's joint head was trained on (the shipped weights: LEAP); one_stage runs only for it."""
    oracle_ibs: int = 5
    """Oracle row: ground-truth IBS drawn per view among the visible stored grasps (as m = 5)."""
    visible_radius_m: float = 0.01
    """Oracle row: a stored grasp is visible when a cloud point lies this close to its grasp point [m]."""
    device: str = "cpu"
    """Torch device of the models and stage 2."""
    workers: int | None = None
    """Evaluator threads (None: all cores; one in a Ray task); the verdicts do not depend on it."""
    runtime_threads: int | None = None
    """Torch threads of ``bench runtime`` (None: torch's default, one per core, what ``cadgrasp predict`` gets).
    ``main`` and ``ablation`` always make a scene with one (``main.parts.PART_THREADS``), so that verdicts do not
    depend on the machine; runtime simulates nothing and times what a user's call costs."""
    stage1: LearnedStage1Config = field(default_factory=LearnedStage1Config)
    """The learned stage 1 (seeds per view, wrist top-k, samplers)."""
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    """IBS ranking and stage 2 (iterations, particles)."""

    def __post_init__(self) -> None:
        own = "MainBenchConfig"
        bad = [r for r in self.rows if r not in ROWS]
        if bad or not self.rows:
            raise ConfigError(own, "rows", self.rows, f"use some of {', '.join(ROWS)}")
        bad = [d for d in self.densities if d not in DENSITIES]
        if bad or not self.densities:
            raise ConfigError(own, "densities", self.densities, f"use some of {', '.join(DENSITIES)}")
        for name in ("views_per_scene", "quick_scenes", "quick_views", "seeds", "oracle_ibs", "n_points"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(own, name, v, "must be an integer >= 1")
        if self.runtime_threads is not None and (
            isinstance(self.runtime_threads, bool)
            or not isinstance(self.runtime_threads, int)
            or self.runtime_threads < 1
        ):
            raise ConfigError(own, "runtime_threads", self.runtime_threads, "must be an integer >= 1 or None")
        if self.scenes_per_density is not None and self.scenes_per_density < 1:
            raise ConfigError(own, "scenes_per_density", self.scenes_per_density, "must be >= 1 or None (all)")
        if not self.visible_radius_m > 0:
            raise ConfigError(own, "visible_radius_m", self.visible_radius_m, "must be > 0 [m]")
        if self.backend not in ("auto", "gl", "raycast"):
            raise ConfigError(own, "backend", self.backend, "use auto, gl or raycast")

    @property
    def scene_count(self) -> int | None:
        return (
            min(self.quick_scenes, self.scenes_per_density or self.quick_scenes)
            if self.quick
            else self.scenes_per_density
        )

    @property
    def view_count(self) -> int:
        return self.quick_views if self.quick else self.views_per_scene

    @property
    def seed_values(self) -> list[int]:
        return [self.seed + i for i in range(self.seeds)]

    def weights(self) -> dict[str, str]:
        return {"scene": self.scene_weights, "wrist": self.wrist_weights, "ibs": self.ibs_weights}

    def stage1_config(self) -> LearnedStage1Config:
        return dataclasses.replace(self.stage1, device=self.device)

    def pipeline_config(self) -> PipelineConfig:
        return dataclasses.replace(self.pipeline, device=self.device)


def ablation_variants(p: PipelineConfig) -> dict[str, tuple[PipelineConfig, str]]:
    """The ablation switches (paper Table 3), one at a time on the full pipeline ``p``, as (stage-2 pipeline,
    IBS choice of ``main.rows.choose_ibs``); every variant optimizes one IBS per view:

    * ``full``: the valid IBS with the largest force-closure score Q, the best of its k particles by energy;
    * ``no_ibs_ranking``: the first IBS candidate (the best wrist pose's), not scored and not filtered (stage 2
      reads all its predicted contacts), the best of its k particles;
    * ``no_grasp_ranking_k1``: the IBS of ``full`` with one particle, no choice among k trials
      (``OptimizerConfig.particles`` = 1);
    * ``no_decomposition``: the IBS of ``full``, one contact class in stage 2, no thumb / other-finger split
      (``OptimizerConfig.decomposition`` False; the IBS model itself still predicts both classes);
    * ``no_critic`` (only when ``p`` has a grasp critic, ``PipelineConfig.critic``): the same without it, the
      particle of the lowest final energy (the official rule)."""
    o = p.optimizer
    out = {
        "full": (p, "best_fc"),
        "no_ibs_ranking": (p, "first"),
        "no_grasp_ranking_k1": (dataclasses.replace(p, optimizer=dataclasses.replace(o, particles=1)), "best_fc"),
        "no_decomposition": (
            dataclasses.replace(p, optimizer=dataclasses.replace(o, decomposition=False)),
            "best_fc",
        ),
    }
    if p.critic is not None:
        out["no_critic"] = (dataclasses.replace(p, critic=None), "best_fc")
    return out


# ---------------------------------------------------------------------------------------------- aggregation
def summarize(records: list[dict], density: str, mode: str, row: str, seeds: list[int]) -> dict:
    """The ``results.<density>.<mode>.<row>`` entry (module docstring)."""
    recs = [r for r in records if r["row"] == row and r["density"] == density]
    graded = [r for r in recs if r["grasp"] and "success" in r]
    n = len(graded)
    succ = sum(r["success"][mode] for r in graded)
    per_seed = []
    for s in seeds:
        g = [r["success"][mode] for r in graded if r["seed"] == s]
        per_seed.append(float(np.mean(g)) if g else None)
    rates = [x for x in per_seed if x is not None]
    by_scene: dict[str, list[bool]] = {}
    for r in graded:
        by_scene.setdefault(r["scene"], []).append(r["success"][mode])
    note = None
    if not n:
        notes = [r["note"] for r in recs if r["note"]]
        note = max(set(notes), key=notes.count) if notes else ("no scenes of this density" if not recs else None)
    return {
        "success_rate": succ / n if n else None,
        "n_grasps": n,
        "std_over_seeds": float(np.std(rates)) if len(rates) >= 2 else None,
        "n_success": int(succ),
        "per_seed": per_seed,
        "scene_mean_success_rate": float(np.mean([np.mean(v) for v in by_scene.values()])) if by_scene else None,
        "views": len(recs),
        "views_without_grasp": sum(not r["grasp"] for r in recs),
        "note": note,
    }


def results_table(records: list[dict], c: MainBenchConfig, rows: list[str]) -> dict:
    return {d: {m: {r: summarize(records, d, m, r, c.seed_values) for r in rows} for m in MODES} for d in c.densities}


def thumb_joints(hand: str) -> list[int]:
    """Indices (in the hand's joint order) of the joints that move the thumb's links."""
    hm = HandModel(hand)
    chain = set(hm.spec.finger_chains[0])
    return sorted(lk.q_index for lk in hm.links if lk.name in chain and lk.q_index >= 0)


def thumb_diversity(records: list[dict], hand: str, rows: list[str]) -> dict:
    """The paper's grasp-diversity analysis for the thumb (its Fig. "diversity"): per thumb joint, the spread of
    the predicted angles over every grasp of a row (std [rad]) and the entropy of their histogram over the joint
    range in 10 bins [bits] (0: one bin, 3.32: uniform), pooled over scenes, views and seeds."""
    hm = HandModel(hand)
    idx = thumb_joints(hand)
    lo, hi = hm.q_lower.numpy(), hm.q_upper.numpy()
    out = {}
    for row in rows:
        q = np.array([r["q"] for r in records if r["row"] == row and r["grasp"]])
        if not len(q):
            out[row] = {"n": 0, "note": "no grasps"}
            continue
        ent, std = [], []
        for j in idx:
            c, _ = np.histogram(np.clip(q[:, j], lo[j], hi[j]), bins=np.linspace(lo[j], hi[j], 11))
            p = c[c > 0] / c.sum()
            ent.append(max(0.0, float(-(p * np.log2(p)).sum())))  # 0, not -0, for one bin
            std.append(float(q[:, j].std()))
        out[row] = {
            "n": int(len(q)),
            "joints": [hm.spec.joint_names[j] for j in idx],
            "std_rad": std,
            "mean_std_rad": float(np.mean(std)),
            "entropy_bits": ent,
            "mean_entropy_bits": float(np.mean(ent)),
        }
    return out


def penetration_summary(records: list[dict], rows: list[str]) -> dict:
    out = {}
    for row in rows:
        p = np.array([r["penetration_mm"] for r in records if r["row"] == row and "penetration_mm" in r])
        out[row] = (
            {
                "n": int(len(p)),
                "mean_mm": float(p.mean()),
                "median_mm": float(np.median(p)),
                "max_mm": float(p.max()),
                "fraction_over_2mm": float(np.mean(p > 2)),
            }
            if len(p)
            else {"n": 0}
        )
    return out


def judge_summary(records: list[dict], rows: list[str]) -> dict:
    """Per row: strict success by the rule before the grasp-pose checks (``success_strict_before``), the robustness
    figures (strict under a gentle squeeze, ``success_strict_gentle``; the share of wrist-jittered copies held,
    ``success_strict_jitter``) and the judge's
    grasp-pose figures on the cover (``grasp_penetration_mm``, ``self_penetration_mm``: median, p90), over the
    simulated grasps; ``{"n": 0}`` for a row without any."""
    out = {}
    for row in rows:
        recs = [r for r in records if r["row"] == row and "success_strict_before" in r]
        if not recs:
            out[row] = {"n": 0}
            continue
        out[row] = {"n": len(recs), "success_strict_before": float(np.mean([r["success_strict_before"] for r in recs]))}
        for k in ("success_strict_gentle", "success_strict_jitter"):  # robustness figures (strict)
            if all(k in r for r in recs):
                out[row][k] = float(np.mean([r[k] for r in recs]))
        for k in ("grasp_penetration_mm", "self_penetration_mm"):
            v = np.array([r[k] for r in recs])
            out[row][k] = {"median": float(np.median(v)), "p90": float(np.percentile(v, 90))}
    return out


def ahead_of_one_stage(results: dict) -> dict:
    """The goal "CADGrasp ahead of the one-stage baseline on every density, in the same run, in both modes":
    per density and mode both rates and ``ahead`` (cadgrasp's success rate strictly above one_stage's; None where
    either row has no rate), and ``met`` (every cell ahead; None when no cell has both rates)."""
    cells: dict = {}
    for density, modes in results.items():
        for mode, rows in modes.items():
            a = (rows.get("cadgrasp") or {}).get("success_rate")
            b = (rows.get("one_stage") or {}).get("success_rate")
            ahead = None if a is None or b is None else bool(a > b)
            cells.setdefault(density, {})[mode] = {"cadgrasp": a, "one_stage": b, "ahead": ahead}
    verdicts = [c["ahead"] for m in cells.values() for c in m.values()]
    met = None if any(v is None for v in verdicts) or not verdicts else all(verdicts)
    return {"cells": cells, "met": met}


GOAL_S_PER_GRASP = 2.0
"""The goal: end to end at most this many seconds per returned grasp on 2 CPU cores."""
CRITIC_GOAL_S_PER_GRASP = 0.1
"""The grasp critic's goal: at most this many seconds added per returned grasp."""


def runtime_table(records: list[dict], rows: list[str]) -> dict:
    """Per row: mean seconds per view of each stage and seconds per returned grasp (stage total / grasps)."""
    out = {}
    for row in rows:
        recs = [r for r in records if r["row"] == row]
        n_grasps = sum(r["grasp"] for r in recs)
        keys = [k for k in STAGE_KEYS if any(k in r["timings"] for r in recs)]
        tot = {k: float(sum(r["timings"].get(k, 0.0) for r in recs)) for k in keys}
        per_view = {k: v / len(recs) for k, v in tot.items()} if recs else {}
        per_grasp = {k: v / n_grasps for k, v in tot.items()} if n_grasps else {}
        for d in (per_view, per_grasp):
            if "scene_network" in d or "wrist_sampling" in d:
                d["wrist_pose_estimation"] = d.get("scene_network", 0.0) + d.get("wrist_sampling", 0.0)
        total = per_grasp.get("total")
        out[row] = {
            "views": len(recs),
            "grasps": int(n_grasps),
            "s_per_view": per_view,
            "s_per_grasp": per_grasp,
            "goal_s_per_grasp": GOAL_S_PER_GRASP,
            "goal_met": None if total is None else bool(total <= GOAL_S_PER_GRASP),
        }
        if "critic" in per_grasp:  # the critic's goal: it adds at most CRITIC_GOAL_S_PER_GRASP per returned grasp
            out[row]["critic_goal_s_per_grasp"] = CRITIC_GOAL_S_PER_GRASP
            out[row]["critic_goal_met"] = bool(per_grasp["critic"] <= CRITIC_GOAL_S_PER_GRASP)
    return out


# ---------------------------------------------------------------------------------------------- entry points
def part_threads(bench: str, c: MainBenchConfig) -> int:
    """Torch threads a scene is made with: one for main and ablation, ``runtime_threads`` (default: torch's, one
    per core) for runtime."""
    return (c.runtime_threads or torch.get_num_threads()) if bench == "runtime" else PART_THREADS


def _header(
    bench: str, layout: DatasetLayout, c: MainBenchConfig, files: list[Path], rows: list[str], code: dict
) -> dict:
    models = {name: model_info(name, w) for name, w in c.weights().items()} if set(rows) - {"oracle"} else {}
    default = bool(models) and all(m["default"] for m in models.values())
    return {
        "benchmark": bench,
        "config": config_to_dict(c) | {"dataset": str(layout.root), "scenes_per_density": c.scene_count},
        "effective": {
            "views_per_scene": c.view_count,
            "seeds": c.seed_values,
            "rows": rows,
            "torch_threads": part_threads(bench, c),
            "evaluator": eval_settings(),
        },
        "device": device_info(c.device),
        "models": models,
        "weights_note": DEFAULT_WEIGHTS_NOTE if default else None,
        "data": data_version(layout, files),
        "code": code,
        "paper": PAPER,
    }


def _main_rows(bench: str, c: MainBenchConfig) -> tuple[str, ...]:
    return c.rows if bench == "main" else tuple(r for r in c.rows if r != "oracle") or ("cadgrasp",)


def row_plan(bench: str, c: MainBenchConfig) -> tuple[list[str], dict[str, str]]:
    """The rows ``bench`` runs, in table order, and the skipped ones with why (nothing is loaded)."""
    if bench == "ablation":
        return list(ablation_variants(c.pipeline_config())), {}
    ran, skipped = [], {}
    for r in _main_rows(bench, c):
        if r == "one_stage" and c.hand != c.one_stage_hand:
            # CADGrasp's IBS are hand-agnostic; the joint head is not
            skipped[r] = f"{c.one_stage_hand} only: the joint head predicts {c.one_stage_hand} joints"
        else:
            ran.append(r)
    return ran, skipped


def bench_rows(bench: str, c: MainBenchConfig) -> dict[str, RowFn]:
    """The rows of ``row_plan(bench, c)`` as ``fn(observation, scene, seed, grasps_file) -> RowOutput``, the
    learned models loaded once (here, or in a worker: ``main.parts.ScenePartWork``)."""
    names, _ = row_plan(bench, c)
    learned = LearnedModels(c.weights(), c.stage1_config()) if set(names) - {"oracle"} else None
    info = {name: model_info(name, w) for name, w in c.weights().items()} if learned else {}
    fns: dict[str, RowFn] = {}
    if bench == "ablation":
        for name, (p, choice) in ablation_variants(c.pipeline_config()).items():
            row = CADGraspRow(learned, c.hand, p, info, choice)
            fns[name] = lambda obs, scene, seed, gf, row=row: row(obs, scene, seed)
        return fns
    for r in names:
        if r == "cadgrasp":
            row = CADGraspRow(learned, c.hand, c.pipeline_config(), info)
            fns[r] = lambda obs, scene, seed, gf, row=row: row(obs, scene, seed)
        elif r == "one_stage":
            row = OneStageRow(learned, c.hand)
            fns[r] = lambda obs, scene, seed, gf, row=row: row(obs, scene, seed)
        elif r == "oracle":
            row = OracleRow(c.hand, c.pipeline_config(), c.oracle_ibs, c.visible_radius_m)
            fns[r] = lambda obs, scene, seed, gf, row=row: row(obs, scene, seed, gf)
    return fns


def _null_rows(results: dict, skipped: dict[str, str]) -> None:
    for d in results.values():
        for m in d.values():
            for r, why in skipped.items():
                m[r] = {"success_rate": None, "n_grasps": 0, "std_over_seeds": None, "note": why}


def _bench_run(
    bench: str,
    dataset: str | Path | DatasetLayout,
    c: MainBenchConfig,
    out: str | Path | None,
    executor: Executor | None,
    progress: Progress | None,
) -> tuple[DatasetLayout, list[str], dict[str, str], dict, tuple]:
    layout = dataset if isinstance(dataset, DatasetLayout) else dataset_layout(dataset)
    ran, skipped = row_plan(bench, c)
    code = code_version()  # before the run: the revision whose code was imported, not one committed meanwhile
    outp = None if out is None else Path(out)
    run = run_scenes(
        bench,
        layout,
        c,
        ran,
        bench_rows,
        outp,
        bench != "runtime",
        executor=executor,
        progress=progress,
        threads=part_threads(bench, c),
    )
    return layout, ran, skipped, code, run


def bench_main(
    dataset: str | Path | DatasetLayout,
    config: MainBenchConfig | None = None,
    out: str | Path | None = None,
    *,
    executor: Executor | None = None,
    progress: Progress | None = None,
) -> dict:
    """Table 1 on our test scenes (module docstring); writes the run folder ``out`` when given. ``executor``
    (``cadgrasp.data.executor``, e.g. Ray) makes the scenes' parts (``main.parts``): the same results."""
    from cadgrasp.bench.main.output import write_main

    c = config or MainBenchConfig()
    layout, ran, skipped, code, (records, scenes, files, wall) = _bench_run("main", dataset, c, out, executor, progress)
    results = results_table(records, c, ran)
    _null_rows(results, skipped)
    r = _header("main", layout, c, files, list(c.rows), code) | {
        "results": results,
        "goals": {"ahead_of_one_stage": ahead_of_one_stage(results)},
        "penetration": penetration_summary(records, ran),
        "judge": judge_summary(records, ran),
        "thumb_diversity": thumb_diversity(records, c.hand, ran),
        "runtime": runtime_table(records, ran),
        "scenes": scenes,
        "grasps": records,
        "wall_s": wall,
    }
    if out is not None:
        r["files"] = write_main(r, Path(out))
    return r


def bench_ablation(
    dataset: str | Path | DatasetLayout,
    config: MainBenchConfig | None = None,
    out: str | Path | None = None,
    *,
    executor: Executor | None = None,
    progress: Progress | None = None,
) -> dict:
    """Table 3 on our test scenes: CADGrasp with each switch of ``ablation_variants`` (default: dense scenes);
    ``executor`` as in ``bench_main``."""
    from cadgrasp.bench.main.output import write_ablation

    c = config or MainBenchConfig(densities=("dense",))
    layout, ran, _, code, (records, scenes, files, wall) = _bench_run("ablation", dataset, c, out, executor, progress)
    r = _header("ablation", layout, c, files, ran, code) | {
        "switches": " ".join(ablation_variants.__doc__.split()),
        "results": results_table(records, c, ran),
        "scenes": scenes,
        "grasps": records,
        "wall_s": wall,
    }
    if out is not None:
        r["files"] = write_ablation(r, Path(out))
    return r


def bench_runtime(
    dataset: str | Path | DatasetLayout,
    config: MainBenchConfig | None = None,
    out: str | Path | None = None,
    *,
    progress: Progress | None = None,
) -> dict:
    """The runtime table: seconds per stage per view and per returned grasp for cadgrasp and one_stage (no
    simulation), beside the paper's (RTX 4090). Always here, in this process: concurrent one-thread tasks on
    shared cores would time the contention, not the pipeline."""
    from cadgrasp.bench.main.output import write_runtime

    c = config or MainBenchConfig()
    layout, ran, skipped, code, (records, scenes, files, wall) = _bench_run("runtime", dataset, c, out, None, progress)
    r = _header("runtime", layout, c, files, ran, code) | {
        "runtime": runtime_table(records, ran),
        "skipped": skipped,
        "scenes": scenes,
        "grasps": records,
        "wall_s": wall,
    }
    if out is not None:
        r["files"] = write_runtime(r, Path(out))
    return r
