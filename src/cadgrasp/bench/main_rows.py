"""The methods (rows) of ``cadgrasp bench main``: each makes at most one grasp per view (the official protocol:
one grasp per view, a view without one is not counted).

* ``cadgrasp``: the learned pipeline (``cadgrasp.predict.CADGrasp``), its best grasp by stage-2 energy.
* ``one_stage``: the DexGraspNet 2.0-style baseline (``cadgrasp.predict.one_stage``), the argmax wrist sample
  with its joint-head joints; LEAP only (the joint head predicts LEAP joints).
* ``oracle``: the upper bound of IBS prediction: ground-truth IBS of the scene's stored (simulator-kept) grasps
  whose grasp point the view sees (within ``visible_radius_m`` of its cloud, the official visibility rule), at
  most ``oracle_ibs`` of them drawn per seed (as the m = 5 candidates of the learned stage 1), each read against
  the view's observed cloud, ranked and optimized by the same stage 2; the lowest-energy grasp.
"""

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from cadgrasp.formats import load_grasps
from cadgrasp.kinematics.registry import get_hand
from cadgrasp.pipeline import GraspPipeline, PipelineConfig
from cadgrasp.predict import CADGrasp, PredictConfig
from cadgrasp.predict.one_stage import OneStageBaseline
from cadgrasp.seeds import derive_seed
from cadgrasp.stage1 import OracleStage1
from cadgrasp.stage1.learned import LearnedStage1, LearnedStage1Config
from cadgrasp.structures import GraspSet, Observation, Scene

ROWS = ("cadgrasp", "one_stage", "oracle")
"""Rows of ``bench main``, in table order."""


@dataclass
class RowOutput:
    """One row's answer for one view: at most one grasp, why there is none, and the seconds per stage."""

    grasps: GraspSet
    note: str | None = None
    timings: dict[str, float] = field(default_factory=dict)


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
        b = self.base
        # pin the cloud sizes read from the training records, so the copy sees what the loaded one would
        cfg = dataclasses.replace(b.cfg, seed=seed, scene_points=b.scene_points, ibs_points=b.ibs_points)
        return LearnedStage1(b.scene_net, b.wrist, b.ibs, cfg)


class CADGraspRow:
    def __init__(self, models: LearnedModels, hand: str, pipeline: PipelineConfig, model_info: dict) -> None:
        self.models, self.hand, self.pipeline, self.model_info = models, hand, pipeline, model_info
        self._by_seed: dict[int, CADGrasp] = {}

    def predictor(self, seed: int) -> CADGrasp:
        """One CADGrasp per seed, reused over the views (building stage 2 samples the hand's point sets)."""
        if seed not in self._by_seed:
            s1 = self.models.stage1(seed)
            cfg = PredictConfig(
                hand=self.hand, top=1, device=s1.cfg.device, seed=seed, stage1=s1.cfg, pipeline=self.pipeline
            )
            self._by_seed[seed] = CADGrasp(s1, cfg, self.model_info)
        return self._by_seed[seed]

    def __call__(self, obs: Observation, scene: Scene, seed: int) -> RowOutput:
        pred = self.predictor(seed)(obs, object_names=scene.object_names())
        if not len(pred):
            why = f"no IBS passed the ranking ({pred.n_valid} valid of {pred.n_candidates} candidates)"
            return RowOutput(empty_grasps(self.hand), why, pred.timings)
        g = pred.grasp_set().subset([0])
        return RowOutput(
            GraspSet(g.hand, g.joint_names, g.T_table_wrist, g.q, g.score, g.target, g.point), None, pred.timings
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
        res = self.pipeline_for(seed).optimize([cands[i] for i in pick])
        t = res.timings
        # the stages of CADGrasp's timings (labelling the scene's IBS, once per scene, counts as generation)
        timings = {
            "ibs_generation": t1 - t0,
            "ibs_ranking": t.get("ibs_ranking", 0.0),
            "optimization": t.get("inputs", 0.0) + t.get("optimization", 0.0),
            "total": time.perf_counter() - t0,
        }
        if not len(res.grasps):
            return RowOutput(empty_grasps(self.hand), "no ground-truth IBS passed the ranking", timings)
        return RowOutput(res.grasps.subset([0]), None, timings)
