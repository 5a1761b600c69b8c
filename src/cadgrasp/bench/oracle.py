"""Oracle benchmark of stage 2: ground-truth IBS of held-out successful grasps -> optimize -> simulate.

For every grasp of ``DIR/grasps/<scene>.npz`` (``DatasetLayout.find_grasps``) that the evaluator confirms
(protocol mode), its IBS is computed from the complete scene geometry (with the grasp's own hand;
``cadgrasp.stage1.OracleStage1``), the grasp is thrown away, the pipeline (``cadgrasp.pipeline``, with
``--hand``, so Allegro runs on LEAP IBS, as the paper's cross-embodiment setting) starts from the IBS alone,
and the result is evaluated in protocol and strict mode. Each IBS is run twice, on the same grasps, once per
``ibs_source``, the cloud stage 2 reads the IBS against (normals, force-closure filter, penetration
constraints):

* ``complete``: the complete-scene point set the labels were made from (an oracle option; no camera has it);
* ``observed``: the single view's partial cloud of one fixed, seeded view per scene (``oracle_view``: the
  first of 16 seeded poses in which every target of the scene's grasps covers >= 200 px at 640 x 480).

Reported per source: success rates, hand-scene penetration at the final grasp pose (exact signed
distances), time per grasp, one record per grasp (``results.full.grasps``: scene, target, outcome and reason per
mode, penetration, final energy), and the same for the ablations: ``no_decomposition`` (one contact class: no
thumb / other-finger decomposition), ``no_ranking_k1`` (k = 1), ``no_penetration`` (no penetration term).
When the IBS come from grasps of the optimized hand, ``recovery`` also says how far the results lie from the
thrown-away grasps (wrist, fingertips), from the labelled IBS and from IBS that determine the grasps
(``cadgrasp.stage2.recovery``): the first measures how much the IBS pins a grasp, the second the
optimizer's convergence.

``attempts = N`` runs every IBS N more times as independent single-particle attempts and reports how often one
attempt succeeds, the lowest-energy attempt, and the best of the N (an oracle choice): how much of stage 2's
failure rate is the draw of one particle rather than the IBS.

As the official pipeline, which makes no grasp from an IBS that fails the force-closure filter (fewer than
``min_kept`` contact voxels in clusters that pass the friction-cone test), grasps whose IBS fails it with
the complete-scene cloud are skipped and counted (``config.invalid_ibs``; ``include_invalid_ibs=True``
optimizes them too). The observed source runs on the same grasps; ``invalid_ibs_among_grasps`` says how
many of them its own filter would have rejected (they fall back to all other-finger contacts).
"""

import dataclasses
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from cadgrasp.bench.device import device_info
from cadgrasp.bench.inputs import MAKE_GRASPS, dataset_layout
from cadgrasp.bench.model_metrics import calibration, roc_auc
from cadgrasp.bench.robustness import jittered
from cadgrasp.data.executor import Executor
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import CadGraspError, ConfigError
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.kinematics.registry import DEFAULT_HAND
from cadgrasp.pipeline import GraspPipeline, PipelineConfig
from cadgrasp.sim_eval import EvalConfig, Evaluator, eval_settings, gentle_squeeze, legacy_rules
from cadgrasp.stage1 import OracleStage1, OracleViewConfig, oracle_view
from cadgrasp.stage2 import EnergyWeights
from cadgrasp.stage2.recovery import determined_inputs, recovery_errors
from cadgrasp.structures import IBS_CLOUD_SOURCES, GraspSet, IBSCandidate, Observation, RankedGrasps, Scene

ABLATIONS = ("no_decomposition", "no_ranking_k1", "no_penetration")
"""JSON names of the ablations (the docs use the same names)."""


@dataclass(frozen=True)
class OracleBenchConfig:
    """Settings of ``cadgrasp bench oracle``."""

    hand: str = DEFAULT_HAND
    """Hand optimized on the IBS (any registered hand; the IBS come from the dataset's grasps)."""
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    """Stage 2 (optimizer iterations and particles, device); the bench sets ``skip_invalid`` itself."""
    ibs_source: Literal["both", "complete", "observed"] = "both"
    """Cloud stage 2 reads the IBS against: the complete scene (oracle), one observed view, or both on the
    same grasps."""
    max_grasps: int | None = None
    """Use at most this many grasps (None: all)."""
    ablations: bool = True
    """Also run the ablations (no_decomposition, no_ranking_k1, no_penetration)."""
    recovery: bool = True
    """Also measure the distances to the thrown-away grasps (one more optimizer run)."""
    include_invalid_ibs: bool = False
    """Also optimize IBS that fail the force-closure filter (the official pipeline skips them)."""
    attempts: int = 0
    """Also run every IBS this many times as independent single-particle attempts (k = 1, each with its own
    initialization and IBS point sample) and report the success of one attempt, of the best of them (an oracle
    choice: the bound a physics-free choice among that many particles could reach) and of the lowest-energy one
    (stage 2's own choice); ``attempts`` results per source (0: off)."""
    stage2_seeds: int = 1
    """Run the full variant with this many stage-2 seeds (``OptimizerConfig.seed`` and the ones after it) and judge
    the bars on their mean: on a few hundred grasps one seed moves the success by a few points (docs/optimize.md,
    "How much of a difference is noise"). ``results.full`` is the first seed's run; ``seeds`` lists every one."""
    view: OracleViewConfig = field(default_factory=OracleViewConfig)
    """The observed view of each scene."""

    def __post_init__(self) -> None:
        if self.ibs_source not in ("both", *IBS_CLOUD_SOURCES):
            raise ConfigError("OracleBenchConfig", "ibs_source", self.ibs_source, "use both, complete or observed")
        if self.max_grasps is not None and (isinstance(self.max_grasps, bool) or self.max_grasps < 1):
            raise ConfigError("OracleBenchConfig", "max_grasps", self.max_grasps, "must be an integer >= 1, or None")
        if isinstance(self.attempts, bool) or not isinstance(self.attempts, int) or self.attempts < 0:
            raise ConfigError("OracleBenchConfig", "attempts", self.attempts, "must be an integer >= 0 (0: off)")
        if isinstance(self.stage2_seeds, bool) or not isinstance(self.stage2_seeds, int) or self.stage2_seeds < 1:
            raise ConfigError("OracleBenchConfig", "stage2_seeds", self.stage2_seeds, "must be an integer >= 1")

    @property
    def sources(self) -> tuple[str, ...]:
        return ("complete", "observed") if self.ibs_source == "both" else (self.ibs_source,)


def _penetration(scene, grasps) -> list[float]:
    """Deepest hand-scene penetration [m] of each grasp at its grasp pose (exact signed distances)."""
    ev = Evaluator(scene, grasps.hand, EvalConfig())
    return [max(0.0, -ev.clearance(grasps.T_table_wrist[i], grasps.q[i])) for i in range(len(grasps))]


def _pen_stats(pen: np.ndarray) -> dict:
    return {
        "mean": float(pen.mean() * 1000),
        "median": float(np.median(pen) * 1000),
        "p90": float(np.percentile(pen, 90) * 1000),
        "max": float(pen.max() * 1000),
        "fraction_over_2mm": float(np.mean(pen > 0.002)),
    }


@dataclass
class _Case:
    scene: Scene
    candidates: dict[str, IBSCandidate]
    """Per ibs source, the ranked candidate of the grasp's ground-truth IBS."""
    reference_penetration_m: float
    grasp: GraspSet
    """The thrown-away grasp (one)."""
    observation: Observation | None = None
    """The oracle's single view of the scene (what a critic reads); None when no source or critic needs it."""


@dataclass(frozen=True)
class _ConfirmScene:
    """Simulation run 1, per scene: which of its stored grasps the evaluator confirms (protocol mode)."""

    root: Path

    def __call__(self, stem: str) -> list[bool]:
        layout = DatasetLayout(self.root)
        scene, grasps = load_scene(layout.scene(stem)), load_grasps(layout.find_grasps(stem))
        return [r.success for r in Evaluator(scene, grasps.hand, EvalConfig()).evaluate(grasps).records]


_OUTCOMES = (
    "protocol",
    "strict",
    "strict_before",
    "reason_protocol",
    "reason_strict",
    "reason_strict_before",
    "penetration_m",
    "grasp_penetration_m",
    "self_penetration_m",
    "strict_gentle",
    "reason_strict_gentle",
    "strict_jitter",
)
"""Per optimized grasp: its verdict and reason under each judge (protocol; strict; strict by the rule before the
grasp-pose checks, ``sim_eval.legacy_rules``), its penetration on the collision geometry (``penetration_m``, as
before) and the judge's grasp-pose check (``grasp_penetration_m``, ``self_penetration_m``: on the cover); and two
robustness figures in strict mode: under a gentle squeeze (``strict_gentle``, ``sim_eval.gentle_squeeze``) and the
share of ``bench.robustness.JITTER`` copies of the grasp with the wrist moved up to 2 mm and turned up to 2 degrees that
succeed (``strict_jitter``, ``bench.robustness``)."""


@dataclass(frozen=True)
class _EvaluateScene:
    """Simulation run 2, per scene: the optimized grasps of its cases in both modes, and their penetration."""

    groups: dict[str, tuple[Scene, GraspSet]]

    def __call__(self, name: str) -> dict[str, list]:
        scene, grasps = self.groups[name]
        out = {k: [] for k in _OUTCOMES}
        judges = {  # built once per scene: every trial starts from a fresh state, so verdicts do not depend on it
            "protocol": Evaluator(scene, grasps.hand, EvalConfig()),
            "strict": Evaluator(scene, grasps.hand, EvalConfig(mode="strict")),
            "strict_before": Evaluator(scene, grasps.hand, legacy_rules(EvalConfig(mode="strict"))),
            "strict_gentle": Evaluator(scene, grasps.hand, gentle_squeeze(EvalConfig(mode="strict"))),
        }
        for i in range(len(grasps)):  # one at a time, as the serial bench always did
            g = grasps.subset([i])
            copies = jittered(g, f"{name}/{i}")
            out["strict_jitter"].append(float(np.mean([r.success for r in judges["strict"].evaluate(copies).records])))
            for mode, ev in judges.items():
                rec = ev.evaluate(g).records[0]
                out[mode].append(rec.success)
                out[f"reason_{mode}"].append(None if rec.success else (rec.reason or "failed"))
                if mode == "protocol":
                    out["grasp_penetration_m"].append(rec.grasp_penetration_m)
                    out["self_penetration_m"].append(rec.self_penetration_m)
            clearance = judges["protocol"].clearance(g.T_table_wrist[0], g.q[0])  # as _penetration
            out["penetration_m"].append(max(0.0, -clearance))
        return out


def _by_scene(executor: Executor | None, work, names: list[str]) -> dict[str, object]:
    """``work(name)`` for every name, here or on ``executor`` (results by name: the order does not matter)."""
    if executor is None or not names:
        return {n: work(n) for n in names}
    with executor:
        return dict(executor.map_unordered(work, names))


def _cases(
    layout: DatasetLayout, c: OracleBenchConfig, ranker: GraspPipeline, executor: Executor | None = None
) -> tuple[list[_Case], int, dict[str, dict]]:
    """The selected grasps, the count skipped by the filter, and per scene the observed view chosen."""
    sources, max_grasps, include_invalid = c.sources, c.max_grasps, c.include_invalid_ibs
    cases, views = [], {}
    skipped = 0  # IBS that fail the force-closure filter (complete-scene cloud)
    stems = [f.stem for f in layout.scene_files() if layout.find_grasps(f.stem) is not None]
    confirmed = None
    if executor is not None:  # every scene's simulation at once (a serial run stops at max_grasps)
        confirmed = _by_scene(executor, _ConfirmScene(layout.root), stems)
    for stem in stems:
        scene, grasps = load_scene(layout.scene(stem)), load_grasps(layout.find_grasps(stem))
        if confirmed is not None:
            ok = confirmed[stem]
        else:
            ok = [r.success for r in Evaluator(scene, grasps.hand, EvalConfig()).evaluate(grasps).records]
        grasps = grasps.subset(np.flatnonzero(ok))
        if not len(grasps):
            continue
        stage1 = OracleStage1(scene, grasps, "complete")
        ref = _penetration(scene, grasps)
        per_source = {"complete": ranker.rank(stage1.candidates("complete"))}
        observation = None
        if "observed" in sources or c.pipeline.critic is not None:
            view = oracle_view(scene, sorted({ibs.target for ibs in stage1.labels}), c.view)
            views[scene.name] = {"try_index": view.try_index, "target_pixels": view.target_pixels}
            observation = view.observation
        if "observed" in sources:
            per_source["observed"] = ranker.rank(stage1.candidates("observed", observation))
        for k in range(len(grasps)):
            if not (per_source["complete"][k].valid or include_invalid):
                skipped += 1
                continue
            cands = {s: per_source[s][k] for s in sources}
            cases.append(_Case(scene, cands, ref[k], grasps.subset([k]), observation))
            if max_grasps and len(cases) >= max_grasps:
                return cases, skipped, views
    return cases, skipped, views


def _evaluate(cases: list[_Case], grasps: GraspSet, executor: Executor | None = None) -> dict[str, list]:
    """Per case (in order), the success of its optimized grasp in protocol and strict mode and its penetration;
    the simulation runs per scene, here or on ``executor``."""
    rows: dict[str, list[int]] = {}
    for i, c in enumerate(cases):
        rows.setdefault(c.scene.name, []).append(i)
    groups = {n: (cases[idx[0]].scene, grasps.subset(idx)) for n, idx in rows.items()}
    per_scene = _by_scene(executor, _EvaluateScene(groups), list(groups))
    out: dict[str, list] = {k: [None] * len(cases) for k in _OUTCOMES}
    for n, idx in rows.items():
        for k, v in per_scene[n].items():
            for j, i in enumerate(idx):
                out[k][i] = v[j]
    return out


def _optimize_and_evaluate(pipe: GraspPipeline, cases: list[_Case], source: str, executor: Executor | None = None):
    """Stage 2 on every case's candidate (one batch), then the simulation: the result, the grasps and energies in
    case order, and the per-case outcomes of ``_evaluate``."""
    res = pipe.optimize([c.candidates[source] for c in cases], observation=[c.observation for c in cases])
    grasps = res.in_candidate_order()
    energy = res.energy[np.argsort(res.candidate_index, kind="stable")]
    return res, grasps, energy, _evaluate(cases, grasps, executor)


def _headline(out: dict[str, list]) -> dict:
    """The success rates and penetration of one set of evaluated grasps."""
    return {
        "success_protocol": float(np.mean(out["protocol"])),
        "success_strict": float(np.mean(out["strict"])),
        "success_strict_before": float(np.mean(out["strict_before"])),
        "success_strict_gentle": float(np.mean(out["strict_gentle"])),
        "success_strict_jitter": float(np.mean(out["strict_jitter"])),
        "grasp_penetration_mm": _pen_stats(np.array(out["grasp_penetration_m"])),
        "failures_strict": dict(Counter(r for r in out["reason_strict"] if r is not None)),
    }


def _critic_summary(res: RankedGrasps, out: dict[str, list], cases: list[_Case], executor: Executor | None) -> dict:
    """With a critic: the same particles chosen by stage 2's energy alone (evaluated here: a paired comparison), and
    how the critic's probabilities of the returned grasps agree with their verdicts."""
    base = res.without_critic
    back = np.argsort(base.candidate_index, kind="stable")
    before = _evaluate(cases, base.grasps.subset(back), executor)
    order = np.argsort(res.candidate_index, kind="stable")
    prob = res.success_probability[order]
    strict = np.asarray(out["strict"], bool)
    cal = calibration(prob, strict)
    return {
        "without_critic": _headline(before),
        "changed_choices": int(
            sum(not np.allclose(a, b) for a, b in zip(res.grasps.subset(order).q, base.grasps.subset(back).q))
        ),  # fmt: skip
        "mean_probability": float(prob.mean()),
        "auc_strict": roc_auc(prob, strict),
        "brier": cal["brier"],
        "ece": cal["ece"],
        "seconds_per_grasp": res.timings.get("critic", 0.0) / len(cases),
        "bars": critic_bars(_headline(out), _headline(before)),
    }


CRITIC_BARS = {"success_protocol": 0.96, "success_strict": 0.94, "strict_gain_points": 8.0}
"""The critic's goals for the oracle with the critic (LEAP, ground-truth IBS): >= 96 % protocol and >= 94 % strict;
the learned pipeline's goal, >= 8 points more strict successes than without the critic, is reported here too."""


def critic_bars(with_critic: dict, without: dict) -> dict:
    """The critic's bars (:data:`CRITIC_BARS`) beside the values, ``{name: {"value", "bar", "met"}}`` and ``met``."""
    gain = 100 * (with_critic["success_strict"] - without["success_strict"])
    values = {"success_protocol": with_critic["success_protocol"], "success_strict": with_critic["success_strict"],
              "strict_gain_points": gain}  # fmt: skip
    out = {k: {"value": float(v), "bar": CRITIC_BARS[k], "met": bool(v >= CRITIC_BARS[k])} for k, v in values.items()}
    out["met"] = all(v["met"] for v in out.values())
    return out


ORACLE_BARS = {
    "leap": {"protocol": 0.90, "strict": 0.85},
    "other": {"protocol": 0.85},
    "grasps": 200,
    "grasp_penetration_median_mm": 2.0,
}
"""The bars on ``bench oracle data/test``: LEAP >= 90 % protocol and >= 85 % strict (today's strict rule, with the
grasp-pose checks), another hand (Allegro) >= 85 % protocol, on >= 200 grasps, and the hands' penetration on the
cover at most 2 mm at the median."""


def oracle_bars(hand: str, full: dict, n_grasps: int) -> dict:
    """The oracle's bars (:data:`ORACLE_BARS`) beside the full variant's success rates: ``{name: {"value", "bar",
    "met"}}`` and ``met`` (all of them)."""
    rates = ORACLE_BARS["leap"] if hand == "leap" else ORACLE_BARS["other"]
    out = {
        f"success_{mode}": {"value": full[f"success_{mode}"], "bar": bar, "met": bool(full[f"success_{mode}"] >= bar)}
        for mode, bar in rates.items()
    }
    out["grasps"] = {"value": n_grasps, "bar": ORACLE_BARS["grasps"], "met": n_grasps >= ORACLE_BARS["grasps"]}
    if "grasp_penetration_mm" in full:
        v, bar = full["grasp_penetration_mm"]["median"], ORACLE_BARS["grasp_penetration_median_mm"]
        out["grasp_penetration_median_mm"] = {"value": v, "bar": bar, "met": bool(v <= bar)}
    out["met"] = all(v["met"] for v in out.values())
    return out


def _run_variant(
    hand: str, cfg: PipelineConfig, cases: list[_Case], source: str, executor: Executor | None = None
) -> tuple[dict, GraspSet]:
    pipe = GraspPipeline(hand, None, cfg)
    res, grasps, energy, out = _optimize_and_evaluate(pipe, cases, source, executor)
    one = pipe.optimize([cases[0].candidates[source]], observation=[cases[0].observation])
    summary = {
        **_headline(out),
        "penetration_mm": _pen_stats(np.array(out["penetration_m"])),
        "self_penetration_mm": _pen_stats(np.array(out["self_penetration_m"])),
        "failures_protocol": dict(Counter(r for r in out["reason_protocol"] if r is not None)),
        "failures_strict_before": dict(Counter(r for r in out["reason_strict_before"] if r is not None)),
        "seconds_per_grasp_batched": res.timings["optimization"] / len(cases),
        "seconds_single_ibs": one.timings["optimization"],
        "mean_final_energy": float(np.mean(res.energy)),
        "grasps": [
            {
                "scene": c.scene.name,
                "target": c.grasp.target[0],
                "success_protocol": bool(out["protocol"][i]),
                "success_strict": bool(out["strict"][i]),
                "reason_protocol": out["reason_protocol"][i],
                "reason_strict": out["reason_strict"][i],
                "success_strict_before": bool(out["strict_before"][i]),
                "success_strict_gentle": bool(out["strict_gentle"][i]),
                "success_strict_jitter": float(out["strict_jitter"][i]),
                "penetration_mm": float(out["penetration_m"][i] * 1000),
                "grasp_penetration_mm": float(out["grasp_penetration_m"][i] * 1000),
                "self_penetration_mm": float(out["self_penetration_m"][i] * 1000),
                "energy": float(energy[i]),
            }
            for i, c in enumerate(cases)
        ],
    }
    if res.without_critic is not None:
        summary["critic"] = _critic_summary(res, out, cases, executor)
    return summary, grasps


def _attempts(
    hand: str, cfg: PipelineConfig, cases: list[_Case], source: str, n: int, executor: Executor | None = None
) -> dict:
    """``n`` independent single-particle attempts per IBS (``OracleBenchConfig.attempts``)."""
    one = dataclasses.replace(cfg, optimizer=dataclasses.replace(cfg.optimizer, particles=1))
    repeated = [c for c in cases for _ in range(n)]  # consecutive copies: one input draw and initialization each
    _, _, energy, out = _optimize_and_evaluate(GraspPipeline(hand, None, one), repeated, source, executor)
    chosen = energy.reshape(len(cases), n).argmin(1)
    r: dict = {"attempts": n}
    for mode in ("protocol", "strict"):
        ok = np.asarray(out[mode], bool).reshape(len(cases), n)
        r[mode] = {
            "success_one_attempt": float(ok.mean()),
            "success_best_of_n": float(ok.any(1).mean()),
            "success_lowest_energy": float(ok[np.arange(len(cases)), chosen].mean()),
            "fraction_all_attempts_fail": float((~ok.any(1)).mean()),
            "fraction_all_attempts_succeed": float(ok.all(1).mean()),
        }
    return r


def _seed_runs(
    hand: str,
    cfg: PipelineConfig,
    cases: list[_Case],
    source: str,
    first: dict,
    n: int,
    executor: Executor | None = None,
) -> dict:
    """The full variant's success per stage-2 seed (``first``: the run of ``cfg``'s own seed) and their mean."""
    seed0 = cfg.optimizer.seed
    runs = [first]
    for k in range(1, n):
        other = dataclasses.replace(cfg, optimizer=dataclasses.replace(cfg.optimizer, seed=seed0 + k))
        runs.append(_run_variant(hand, other, cases, source, executor)[0])
    per = [
        {"seed": seed0 + k, "success_protocol": r["success_protocol"], "success_strict": r["success_strict"]}
        for k, r in enumerate(runs)
    ]
    mean = {m: float(np.mean([p[m] for p in per])) for m in ("success_protocol", "success_strict")}
    spread = {m: float(np.ptp([p[m] for p in per])) for m in ("success_protocol", "success_strict")}
    return {"per_seed": per, "mean": mean, "range": spread}


def _reference(hand: str, cases: list[_Case]) -> GraspSet:
    refs = [c.grasp for c in cases]
    return GraspSet(
        hand,
        refs[0].joint_names,
        np.concatenate([g.T_table_wrist for g in refs]),
        np.concatenate([g.q for g in refs]),
    )


def _determined(
    hand: str, cfg: PipelineConfig, cases: list[_Case], ref: GraspSet, executor: Executor | None = None
) -> dict:
    opt = GraspPipeline(hand, None, cfg).optimizer
    # The labelled IBS (frame, target) is the same whichever cloud a source attaches; take any source's.
    ibs = [next(iter(c.candidates.values())).ibs for c in cases]
    T_table_ibs = np.stack([i.T_table_ibs for i in ibs])
    det = opt.optimize(determined_inputs(opt, ref, T_table_ibs), [i.target for i in ibs])
    out = _evaluate(cases, det.grasps, executor)
    return recovery_errors(ref, det.grasps).summary() | {
        "success_protocol": float(np.mean(out["protocol"])),
        "success_strict": float(np.mean(out["strict"])),
    }


def bench_oracle(
    dataset: str | Path | DatasetLayout, config: OracleBenchConfig | None = None, executor: Executor | None = None
) -> dict:
    """Stage 2 from the ground-truth IBS of the dataset's simulator-confirmed grasps (module docstring).
    ``executor`` (:mod:`cadgrasp.data.executor`, e.g. Ray) runs the simulations per scene; the optimizer runs
    here, batched over every grasp. The results are the same (timings aside)."""
    c = config or OracleBenchConfig()
    layout = dataset if isinstance(dataset, DatasetLayout) else dataset_layout(dataset, grasps=True)
    hand, sources, device = c.hand, c.sources, c.pipeline.device
    base = c.pipeline
    ranker = GraspPipeline(hand, None, dataclasses.replace(base, skip_invalid=False))
    cases, skipped, views = _cases(layout, c, ranker, executor)
    if not cases:
        why = f" ({skipped} whose IBS fail the force-closure filter; --invalid-ibs includes them)" if skipped else ""
        raise CadGraspError(
            f"no simulator-confirmed grasps under {layout.grasps_dir}{why}; make a set with {MAKE_GRASPS}"
        )
    # the grasps were selected above; every variant and source runs on all of them
    full = dataclasses.replace(base, skip_invalid=False)
    variants = {"full": full}
    if c.ablations:
        o = full.optimizer
        variants["no_decomposition"] = dataclasses.replace(full, optimizer=dataclasses.replace(o, decomposition=False))
        variants["no_ranking_k1"] = dataclasses.replace(full, optimizer=dataclasses.replace(o, particles=1))
        variants["no_penetration"] = dataclasses.replace(
            full, optimizer=dataclasses.replace(o, weights=EnergyWeights(penetration=0.0))
        )
    per_source, full_grasps = {}, {}
    for source in sources:
        runs = {name: _run_variant(hand, cfg, cases, source, executor) for name, cfg in variants.items()}
        full_grasps[source] = runs["full"][1]
        seeds = _seed_runs(hand, full, cases, source, runs["full"][0], c.stage2_seeds, executor)
        per_source[source] = {
            "invalid_ibs_among_grasps": int(sum(not c.candidates[source].valid for c in cases)),
            "results": {name: r[0] for name, r in runs.items()},
            "seeds": seeds,
            "bars": oracle_bars(
                hand, {**seeds["mean"], "grasp_penetration_mm": runs["full"][0]["grasp_penetration_mm"]}, len(cases)
            ),
        }
        if c.attempts:
            per_source[source]["attempts"] = _attempts(hand, full, cases, source, c.attempts, executor)
        if source == "observed":
            per_source[source]["views"] = views
    rec = None
    if c.recovery:
        if cases[0].grasp.hand != hand:
            rec = {"skipped": f"the IBS come from {cases[0].grasp.hand} grasps; recovery compares grasps of one hand"}
        else:
            ref = _reference(hand, cases)
            rec = {
                "labelled_ibs": {s: recovery_errors(ref, g).summary() for s, g in full_grasps.items()},
                "determined_ibs": _determined(hand, full, cases, ref, executor),
            }
    return {
        "benchmark": "oracle",
        "config": {
            "hand": hand,
            "ibs_hand": cases[0].grasp.hand,
            "dataset": str(layout.root),
            "grasps": len(cases),
            "invalid_ibs": skipped,
            "include_invalid_ibs": c.include_invalid_ibs,
            "attempts": c.attempts,
            "particles": base.optimizer.particles,
            "iterations": base.optimizer.iterations,
            "stage2_seed": base.optimizer.seed,
            "stage2_seeds": c.stage2_seeds,
            "energy_weights": dataclasses.asdict(base.optimizer.weights.for_hand(hand)),
            "device": device,
            "ibs": "ground truth (labelled from the complete scene geometry)",
            "ibs_sources": list(sources),
            "observed_view": dataclasses.asdict(c.view) if "observed" in sources else None,
            "evaluator": eval_settings(),
        },
        "device": device_info(device),
        "reference_penetration_mm": _pen_stats(np.array([c.reference_penetration_m for c in cases])),
        "ibs_source": per_source,
        "recovery": rec,
    }
