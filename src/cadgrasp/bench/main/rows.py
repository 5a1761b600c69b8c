"""The methods (rows) of ``cadgrasp bench main``: each makes at most one grasp per view (the official protocol:
one grasp per view, a view without one is not counted).

The IBS rows optimize **one IBS per view** (official CADGrasp, docs/benchmark.md): stage 1's m candidates are
ranked by force closure, the valid one with the largest score Q is chosen (``choose_ibs``; none valid: the view
makes no grasp), and stage 2 optimizes k particles on it and keeps the one with the lowest final energy.

* ``cadgrasp``: the learned pipeline (``cadgrasp.predict.CADGrasp``) on the one chosen IBS (``OneIBSPerView``).
* ``one_stage``: the DexGraspNet 2.0-style baseline (``cadgrasp.predict.one_stage``), the argmax wrist sample
  with its joint-head joints; LEAP only (the joint head predicts LEAP joints).
* ``oracle``: the upper bound of IBS prediction: ground-truth IBS of the scene's stored (simulator-kept) grasps
  whose grasp point the view sees (within ``visible_radius_m`` of its cloud, the official visibility rule), at
  most ``oracle_ibs`` of them drawn per seed (as the m = 5 candidates of the learned stage 1), each read against
  the view's observed cloud, ranked the same way (the valid one with the largest Q) and optimized by the same
  stage 2.
"""

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.formats import load_grasps
from cadgrasp.ibs.ranking import FCConfig
from cadgrasp.kinematics.registry import get_hand
from cadgrasp.pipeline import GraspPipeline, PipelineConfig, propose_ranked
from cadgrasp.predict import CADGrasp, PredictConfig
from cadgrasp.predict.one_stage import OneStageBaseline
from cadgrasp.seeds import derive_seed
from cadgrasp.stage1 import OracleStage1
from cadgrasp.stage1.learned import LearnedStage1, LearnedStage1Config
from cadgrasp.structures import GraspSet, IBSCandidate, Observation, Scene

ROWS = ("cadgrasp", "one_stage", "oracle")
"""Rows of ``bench main``, in table order."""

IBS_CHOICES = ("best_fc", "first")
"""How the one IBS of a view is chosen (``choose_ibs``): ``best_fc`` the official IBS ranking; ``first`` none
(the paper's "w/o IBS ranking")."""

MIN_SURFACE_VOXELS = 4
"""Stage 2 reads normals off at least this many IBS-surface voxels (``cadgrasp.stage2.prepare_inputs``)."""


@dataclass
class RowOutput:
    """One row's answer for one view: at most one grasp, why there is none, and the seconds per stage."""

    grasps: GraspSet
    note: str | None = None
    timings: dict[str, float] = field(default_factory=dict)
    ibs: dict | None = None
    """IBS rows: which candidate the view's grasp came from (``ibs_record``), None for one_stage."""


def choose_ibs(candidates: list[IBSCandidate], rule: str) -> int | None:
    """Index of the one candidate a view's grasp is optimized from; None: the view makes no grasp.

    ``best_fc``: among the ranked candidates that pass the force-closure filter, the one with the largest Q, the
    first on ties (official §5: "per view, take the valid candidate with the largest Q"); ``first``: candidate 0,
    whatever its score (stage 1 lists them wrist by wrist, best wrist score first)."""
    if rule not in IBS_CHOICES:
        raise ConfigError("choose_ibs", "rule", rule, f"use one of {', '.join(IBS_CHOICES)}")
    if rule == "first":
        return 0 if candidates else None
    if not all(c.ranked for c in candidates):
        raise InputError("choose_ibs('best_fc') needs ranked candidates; score them first (GraspPipeline.rank)")
    valid = [i for i, c in enumerate(candidates) if c.valid]
    return max(valid, key=lambda i: candidates[i].fc_score) if valid else None


def ibs_record(candidates: list[IBSCandidate], rule: str, chosen: int | None) -> dict:
    """What a view's record says about its IBS choice (JSON): the rule, every candidate's Q and validity (None:
    not scored) and the chosen index."""

    def q(c: IBSCandidate) -> float | None:
        return None if c.fc_score is None or not np.isfinite(c.fc_score) else round(float(c.fc_score), 6)

    scored = [c.ranked and c.fc_score is not None for c in candidates]
    return {
        "rule": rule,
        "candidates": len(candidates),
        "fc_score": [q(c) if s else None for c, s in zip(candidates, scored)],
        "valid": [bool(c.valid) if s else None for c, s in zip(candidates, scored)],
        "chosen": chosen,
    }


class OneIBSPerView:
    """A stage 1 that hands stage 2 the one IBS of a view (``choose_ibs``) out of ``inner``'s candidates.

    ``best_fc`` scores the candidates by force closure first (seconds in ``ranking_s``); ``first`` scores
    nothing: its candidate goes to stage 2 marked as ranked but not shown valid (``valid`` False, no kept
    contacts), so a pipeline with ``skip_invalid`` False optimizes it against all its predicted contacts.
    ``best_fc`` asks ``inner`` for up to ``rounds`` rounds of candidates (``cadgrasp.pipeline.propose_ranked``),
    ``first`` for one. After each ``propose``: ``record`` (``ibs_record``, with ``rounds``: how many were
    proposed) and ``why`` (why there is no IBS, or None)."""

    def __init__(self, inner, rule: str, force_closure: FCConfig | None = None, rounds: int = 1) -> None:
        if rule not in IBS_CHOICES:
            raise ConfigError("OneIBSPerView", "rule", rule, f"use one of {', '.join(IBS_CHOICES)}")
        if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 1:
            raise ConfigError("OneIBSPerView", "rounds", rounds, "must be an integer >= 1")
        self.inner, self.rule, self.fc, self.rounds = inner, rule, force_closure or FCConfig(), rounds
        self.ranking_s = 0.0
        self.record: dict | None = None
        self.why: str | None = None

    @property
    def cfg(self):
        return self.inner.cfg

    @property
    def last_timings(self) -> dict[str, float]:
        return getattr(self.inner, "last_timings", {})

    def propose(self, observation: Observation | None) -> list[IBSCandidate]:
        if self.rule == "best_fc":
            cands, t, rounds = propose_ranked(self.inner, observation, self.rounds, self.fc)
            self.ranking_s = t["ibs_ranking"]
        else:
            cands, self.ranking_s, rounds = self.inner.propose(observation), 0.0, 1
        i = choose_ibs(cands, self.rule)
        self.record = ibs_record(cands, self.rule, i)
        self.record["rounds"] = rounds
        self.why = None
        if i is None:
            n_valid = sum(bool(c.valid) for c in cands)
            self.why = (
                f"no IBS passed the ranking ({n_valid} valid of {len(cands)} candidates)"
                if cands
                else "stage 1 proposed no IBS"
            )
            return []
        c = cands[i]
        if self.rule == "first":
            if len(c.ibs.occupancy) < MIN_SURFACE_VOXELS:
                self.why = (
                    f"the first IBS has {len(c.ibs.occupancy)} surface voxels (stage 2 needs {MIN_SURFACE_VOXELS})"
                )
                self.record["chosen"] = None
                return []
            c = dataclasses.replace(c, valid=False, fc_score=None, kept_other=None, kept_thumb=None)
        return [c]


def empty_grasps(hand: str) -> GraspSet:
    spec = get_hand(hand)
    return GraspSet(spec.name, spec.joint_names, np.zeros((0, 4, 4)), np.zeros((0, spec.num_joints)), target=[])


class LearnedModels:
    """The three stage-1 models loaded once; a fresh, seeded ``LearnedStage1`` per seed on the same models."""

    def __init__(self, weights: dict[str, str], stage1: LearnedStage1Config) -> None:
        self.weights = dict(weights)
        self.base = LearnedStage1.from_pretrained(
            scene=weights["scene"], wrist=weights["wrist"], ibs=weights["ibs"], config=stage1
        )

    def stage1(self, seed: int) -> LearnedStage1:
        return self.base.reseeded(seed)


class CADGraspRow:
    """The learned pipeline on one IBS per view, chosen by ``ibs_choice`` (``OneIBSPerView``)."""

    def __init__(
        self,
        models: LearnedModels,
        hand: str,
        pipeline: PipelineConfig,
        model_info: dict,
        ibs_choice: str = "best_fc",
    ) -> None:
        if ibs_choice not in IBS_CHOICES:
            raise ConfigError("CADGraspRow", "ibs_choice", ibs_choice, f"use one of {', '.join(IBS_CHOICES)}")
        # the unscored candidate of "first" must reach stage 2; "best_fc" hands it only a valid one
        self.pipeline = dataclasses.replace(pipeline, skip_invalid=ibs_choice == "best_fc")
        self.models, self.hand, self.model_info, self.ibs_choice = models, hand, model_info, ibs_choice
        self._by_seed: dict[int, CADGrasp] = {}

    def predictor(self, seed: int) -> CADGrasp:
        """One CADGrasp per seed, reused over the views (building stage 2 samples the hand's point sets)."""
        if seed not in self._by_seed:
            p = self.pipeline
            s1 = OneIBSPerView(self.models.stage1(seed), self.ibs_choice, p.force_closure, p.ibs_rounds)
            cfg = PredictConfig(
                hand=self.hand, top=1, device=s1.cfg.device, seed=seed, stage1=s1.cfg, pipeline=self.pipeline
            )
            self._by_seed[seed] = CADGrasp(s1, cfg, self.model_info)
        return self._by_seed[seed]

    def __call__(self, obs: Observation, scene: Scene, seed: int) -> RowOutput:
        predictor = self.predictor(seed)
        pred = predictor(obs, object_names=scene.object_names())
        s1 = predictor.stage1
        # CADGrasp times the ranking of the pipeline, which finds the one candidate already scored
        timings = dict(pred.timings)
        timings["ibs_ranking"] = timings.get("ibs_ranking", 0.0) + s1.ranking_s
        if not len(pred):
            return RowOutput(empty_grasps(self.hand), s1.why or "stage 2 made no grasp", timings, s1.record)
        g = pred.grasp_set().subset([0])
        return RowOutput(
            GraspSet(g.hand, g.joint_names, g.T_table_wrist, g.q, g.score, g.target, g.point), None, timings, s1.record
        )


class OneStageRow:
    def __init__(self, models: LearnedModels, hand: str) -> None:
        self.models, self.hand = models, hand
        self._by_seed: dict[int, OneStageBaseline] = {}

    def __call__(self, obs: Observation, scene: Scene, seed: int) -> RowOutput:
        if seed not in self._by_seed:
            self._by_seed[seed] = OneStageBaseline(self.models.stage1(seed), self.hand)
        pred = self._by_seed[seed](obs)
        return RowOutput(pred.grasps, None, pred.timings)


class OracleRow:
    """Ground-truth IBS of the scene's stored grasps (labelled once per scene), see the module docstring."""

    def __init__(self, hand: str, pipeline: PipelineConfig, oracle_ibs: int, visible_radius_m: float) -> None:
        self.hand, self.pipeline, self.oracle_ibs, self.radius = hand, pipeline, oracle_ibs, visible_radius_m
        self._stage1: dict[str, OracleStage1 | None] = {}
        self._pipes: dict[int, GraspPipeline] = {}

    def pipeline_for(self, seed: int) -> GraspPipeline:
        if seed not in self._pipes:
            p = self.pipeline
            cfg = dataclasses.replace(
                p,
                optimizer=dataclasses.replace(p.optimizer, seed=seed),
                inputs=dataclasses.replace(p.inputs, seed=seed),
            )
            self._pipes[seed] = GraspPipeline(self.hand, None, cfg)
        return self._pipes[seed]

    def stage1_for(self, scene: Scene, grasps_file) -> OracleStage1 | None:
        if scene.name not in self._stage1:
            g = None if grasps_file is None else load_grasps(grasps_file)
            self._stage1[scene.name] = OracleStage1(scene, g, "observed") if g is not None and len(g) else None
        return self._stage1[scene.name]

    def __call__(self, obs: Observation, scene: Scene, seed: int, grasps_file=None) -> RowOutput:
        s1 = self.stage1_for(scene, grasps_file)
        if s1 is None:
            return RowOutput(empty_grasps(self.hand), "the scene has no stored grasps")
        t0 = time.perf_counter()
        labels = s1.labels
        origins = np.stack([ibs.T_table_ibs[:3, 3] for ibs in labels])
        d, _ = cKDTree(np.asarray(obs.points_table, dtype=np.float64)).query(origins, distance_upper_bound=self.radius)
        seen = np.flatnonzero(np.isfinite(d))
        if not len(seen):
            return RowOutput(empty_grasps(self.hand), "the view sees no stored grasp's grasp point")
        rng = np.random.default_rng(derive_seed(seed, scene.name, obs.source, "oracle-ibs"))
        pick = np.sort(rng.choice(seen, size=min(self.oracle_ibs, len(seen)), replace=False))
        cands = s1.candidates("observed", obs)
        t1 = time.perf_counter()
        pipe = self.pipeline_for(seed)
        ranked = pipe.rank([cands[i] for i in pick])
        chosen = choose_ibs(ranked, "best_fc")
        record = ibs_record(ranked, "best_fc", chosen)
        t2 = time.perf_counter()
        # the stages of CADGrasp's timings (labelling the scene's IBS, once per scene, counts as generation)
        timings = {"ibs_generation": t1 - t0, "ibs_ranking": t2 - t1}
        if chosen is None:
            timings["total"] = time.perf_counter() - t0
            return RowOutput(empty_grasps(self.hand), "no ground-truth IBS passed the ranking", timings, record)
        res = pipe.optimize([ranked[chosen]])
        timings["optimization"] = res.timings.get("inputs", 0.0) + res.timings.get("optimization", 0.0)
        timings["total"] = time.perf_counter() - t0
        return RowOutput(res.grasps.subset([0]), None, timings, record)
