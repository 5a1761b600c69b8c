"""The typed result of ``CADGrasp(observation)``: K ranked grasps in the table and camera frames.

Per grasp: the wrist pose (``T_table_wrist``; ``T_camera_wrist`` when the observation has a camera pose),
the joints, the evaluator's pre-grasp (fingertips opened, wrist backed off) and squeeze joints (the same
fingertip-offset solve as ``cadgrasp.sim_eval.compute_waypoints``, so a robot replays what the simulator
judged), the stage-2 energy and score, the wrist-pose seed, the object it is on (when the observation
is labelled) and the IBS candidate it was optimized from.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from cadgrasp.ibs.ranking import scene_tree
from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.sim_eval.config import EvalConfig
from cadgrasp.sim_eval.waypoints import compute_waypoints
from cadgrasp.structures import GraspSet, IBSCandidate, Observation, RankedGrasps

STAGES = ("scene_network", "wrist_sampling", "ibs_generation", "ibs_ranking", "optimization", "critic")
"""The stages of a prediction's ``timings`` (the paper's runtime table splits wrist pose estimation, IBS
generation, IBS ranking, and grasp optimization and ranking); ``timings`` also has ``postprocessing`` (the
pre-grasp and squeeze solve, object assignment) and ``total`` (the whole call, wall clock)."""

PAPER_SECONDS_PER_GRASP = {
    "wrist_pose_estimation": 1.38,
    "ibs_generation": 1.39,
    "ibs_ranking": 0.71,
    "optimization": 3.03,
    "total": 6.51,
}
"""The paper's runtime table (seconds per grasp, one RTX 4090, mean of 50 runs; another benchmark)."""


@dataclass
class Prediction:
    """K grasps of one hand for one observation, best (lowest stage-2 energy) first."""

    hand: str
    joint_names: tuple[str, ...]
    """The hand's joint order (of ``q``, ``q_pregrasp`` and ``q_squeeze``)."""
    T_table_wrist: np.ndarray
    """(K, 4, 4) pose of the hand's root body in the table frame (z up, table top at z = 0) [m]."""
    T_camera_wrist: np.ndarray | None
    """(K, 4, 4) the same poses in the camera frame (OpenCV); None when the observation has no camera pose."""
    T_table_camera: np.ndarray | None
    """(4, 4) the observation's camera pose, so that ``T_table_camera @ T_camera_wrist == T_table_wrist``."""
    q: np.ndarray
    """(K, J) grasp joints [rad], clamped to the joint limits."""
    q_pregrasp: np.ndarray
    """(K, J) pre-grasp joints [rad]: every fingertip opened ``pregrasp_open_m`` outward (the evaluator's)."""
    T_table_pregrasp: np.ndarray
    """(K, 4, 4) pre-grasp wrist pose: backed off ``pregrasp_backoff_m`` along palm +z, table frame."""
    q_squeeze: np.ndarray
    """(K, J) squeeze joints [rad]: fingertip targets ``squeeze_m`` inward, parallel to the palm."""
    energy: np.ndarray
    """(K,) final stage-2 energy (lower is better)."""
    point: np.ndarray
    """(K, 3) grasp point [m], table frame: the origin of the IBS frame the grasp was optimized in."""
    seed_index: np.ndarray
    """(K,) int64: the stage-1 seed (scene point) the wrist pose was sampled at; -1 when unknown."""
    wrist_index: np.ndarray
    """(K,) int64: the wrist-pose candidate the grasp's IBS was made in; -1 when unknown."""
    object_label: np.ndarray
    """(K,) int64: segment label (k + 1 = object k) of the labelled object point nearest the grasp point;
    -1 when the observation has no labels."""
    object_distance_m: np.ndarray
    """(K,) distance from the grasp point to that object point [m]; inf when unknown."""
    target: list[str | None]
    """(K) the object's name when names were given with the observation, else None."""
    fc_score: np.ndarray
    """(K,) force-closure score Q of the grasp's IBS candidate (the IBS ranking)."""
    candidates: list[IBSCandidate]
    """(K) the IBS candidate each grasp came from (its predicted sparse IBS, for pictures)."""
    pregrasp_ok: np.ndarray
    """(K,) bool: the opening solve moved every fingertip as asked (the evaluator's ``open_ok``)."""
    squeeze_ok: np.ndarray
    """(K,) bool: the squeeze solve moved every fingertip as asked (the evaluator's ``squeeze_ok``)."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds per stage (:data:`STAGES`), ``postprocessing`` and ``total``, for this one call."""
    n_candidates: int = 0
    """IBS candidates stage 1 proposed."""
    n_valid: int = 0
    """Of them, how many passed the force-closure filter (stage 2 optimized those)."""
    source: str = ""
    """The observation's source."""
    success_probability: np.ndarray | None = None
    """(K,) the grasp critic's P(strict success) of each grasp (``PipelineConfig.critic``), so a robot can decide
    whether to execute; None when the pipeline ran without a critic."""

    def __len__(self) -> int:
        return int(self.T_table_wrist.shape[0])

    @property
    def score(self) -> np.ndarray:
        """(K,) higher is better: minus the stage-2 energy (as ``RankedGrasps``)."""
        return -self.energy

    @property
    def seconds_per_grasp(self) -> dict[str, float]:
        """Each timed stage (and the total) divided by the number of returned grasps (the paper's unit);
        empty when no grasp was returned."""
        if not len(self):
            return {}
        return {k: v / len(self) for k, v in self.timings.items()}

    def joints(self, i: int, which: str = "grasp") -> dict[str, float]:
        """Grasp ``i``'s joints by name [rad]; ``which``: ``grasp``, ``pregrasp`` or ``squeeze``."""
        q = {"grasp": self.q, "pregrasp": self.q_pregrasp, "squeeze": self.q_squeeze}[which]
        return {n: float(v) for n, v in zip(self.joint_names, q[i])}

    def grasp_set(self) -> GraspSet:
        """The grasps as a ``GraspSet`` (table frame) whose extras carry the rest, one column each:
        ``T_camera_wrist_<r><c>`` (rows 0-2 of the camera-frame pose, when known), ``pregrasp_<joint>``,
        ``squeeze_<joint>``, ``energy``, ``fc_score``, ``seed_index``, ``wrist_index``, ``object_label``,
        ``pregrasp_ok``, ``squeeze_ok``. :func:`cadgrasp.predict.prediction_columns` reads them back."""
        extras: dict[str, np.ndarray] = {}
        if self.T_camera_wrist is not None:
            for r in range(3):
                for c in range(4):
                    extras[f"T_camera_wrist_{r}{c}"] = self.T_camera_wrist[:, r, c].astype(np.float64)
        for j, name in enumerate(self.joint_names):
            extras[f"pregrasp_{name}"] = self.q_pregrasp[:, j].astype(np.float64)
        for j, name in enumerate(self.joint_names):
            extras[f"squeeze_{name}"] = self.q_squeeze[:, j].astype(np.float64)
        extras["energy"] = self.energy.astype(np.float64)
        # -inf (an invalid IBS optimized anyway) is not storable: the format keeps finite floats only.
        extras["fc_score"] = np.nan_to_num(self.fc_score.astype(np.float64), neginf=-1.0, posinf=1.0)
        extras["seed_index"] = self.seed_index.astype(np.int64)
        extras["wrist_index"] = self.wrist_index.astype(np.int64)
        extras["object_label"] = self.object_label.astype(np.int64)
        extras["pregrasp_ok"] = self.pregrasp_ok.astype(bool)
        extras["squeeze_ok"] = self.squeeze_ok.astype(bool)
        if self.success_probability is not None:
            extras["success_probability"] = self.success_probability.astype(np.float64)
        return GraspSet(
            self.hand,
            self.joint_names,
            self.T_table_wrist.copy(),
            self.q.copy(),
            score=self.score.astype(np.float64),
            target=list(self.target),
            point=self.point.copy(),
            extras=extras,
        )

    def to_dict(self) -> dict:
        """Plain JSON of every grasp (poses as nested lists, joints by name) and the timings."""
        grasps = []
        for i in range(len(self)):
            g = {
                "rank": i,
                "score": float(self.score[i]),
                "energy": float(self.energy[i]),
                "success_probability": None if self.success_probability is None else float(self.success_probability[i]),
                "fc_score": _finite_or_none(self.fc_score[i]),
                "object": self.target[i],
                "object_label": int(self.object_label[i]),
                "object_distance_m": _finite_or_none(self.object_distance_m[i]),
                "seed_index": int(self.seed_index[i]),
                "wrist_index": int(self.wrist_index[i]),
                "point_table": np.round(self.point[i], 6).tolist(),
                "T_table_wrist": np.round(self.T_table_wrist[i], 9).tolist(),
                "T_camera_wrist": None if self.T_camera_wrist is None else np.round(self.T_camera_wrist[i], 9).tolist(),
                "T_table_pregrasp": np.round(self.T_table_pregrasp[i], 9).tolist(),
                "joints": self.joints(i),
                "pregrasp_joints": self.joints(i, "pregrasp"),
                "squeeze_joints": self.joints(i, "squeeze"),
                "pregrasp_ok": bool(self.pregrasp_ok[i]),
                "squeeze_ok": bool(self.squeeze_ok[i]),
            }
            grasps.append(g)
        return {
            "hand": self.hand,
            "n_grasps": len(self),
            "n_candidates": self.n_candidates,
            "n_valid": self.n_valid,
            "source": self.source,
            "timings_s": dict(self.timings),
            "seconds_per_grasp": self.seconds_per_grasp,
            "grasps": grasps,
        }


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def prediction_columns(grasps: GraspSet) -> dict[str, np.ndarray]:
    """What :meth:`Prediction.grasp_set` stored in a grasp file's extras, as arrays again:
    ``T_camera_wrist`` (N, 4, 4) (absent when the file has no camera-frame columns), ``q_pregrasp`` and
    ``q_squeeze`` (N, J) in ``grasps.joint_names`` order."""
    ex, n = grasps.extras, len(grasps)
    out: dict[str, np.ndarray] = {}
    if "T_camera_wrist_00" in ex:
        T = np.tile(np.eye(4), (n, 1, 1))
        for r in range(3):
            for c in range(4):
                T[:, r, c] = ex[f"T_camera_wrist_{r}{c}"]
        out["T_camera_wrist"] = T
    for key, prefix in (("q_pregrasp", "pregrasp_"), ("q_squeeze", "squeeze_")):
        if all(prefix + j in ex for j in grasps.joint_names):
            out[key] = np.stack([ex[prefix + j] for j in grasps.joint_names], axis=1).reshape(n, -1)
    return out


def assign_objects(
    observation: Observation, point_table: np.ndarray, object_names: list[str] | None = None
) -> tuple[np.ndarray, np.ndarray, list[str | None]]:
    """Per grasp point (K, 3) [m] table frame: the label of the nearest object-labelled observation point
    (K,) int64 (-1 without labels or object points), its distance (K,) [m] (inf when unknown) and the
    object's name (label k + 1 -> ``object_names[k]``; None without names)."""
    K = len(point_table)
    labels = observation.labels
    none = (np.full(K, -1, np.int64), np.full(K, np.inf), [None] * K)
    if labels is None or not K:
        return none
    obj = np.asarray(labels) > 0
    if not obj.any():
        return none
    pts = np.asarray(observation.points_table, np.float64)[obj]
    dist, idx = cKDTree(pts).query(np.asarray(point_table, np.float64))
    lab = np.asarray(labels)[obj][idx].astype(np.int64)
    names = [
        object_names[k - 1] if object_names is not None and 0 < k <= len(object_names) else None for k in lab.tolist()
    ]
    return lab, np.asarray(dist, np.float64), names


def seed_rows(observation: Observation, origin_table: np.ndarray, tol_m: float = 1e-6) -> np.ndarray:
    """(K,) int64 row of the observation point at each IBS frame origin (K, 3) [m] table frame (within
    ``tol_m``; float32 storage rounds the points), -1 where no point is there."""
    if not len(origin_table):
        return np.zeros(0, np.int64)
    # the cloud's tree, by content: the force-closure ranking built it for this cloud already
    dist, idx = scene_tree(observation.points_table).query(origin_table)
    return np.where(dist <= tol_m, idx, -1).astype(np.int64)


def build_prediction(
    ranked: RankedGrasps,
    observation: Observation,
    top: int,
    waypoints: EvalConfig,
    object_names: list[str] | None = None,
    timings: dict[str, float] | None = None,
    hand_model: HandModel | None = None,
) -> Prediction:
    """The first ``top`` grasps of ``ranked`` as a :class:`Prediction` (``timings`` copied as they are).

    The seed of a grasp is the observation row its IBS frame is anchored at: the learned stage 1 puts the
    frame's origin at the raw seed point (as the official CADGrasp), so the row is found exactly; a frame
    anchored elsewhere (the oracle's ground-truth grasp points) has no seed (-1)."""
    g = ranked.grasps.subset(np.arange(min(top, len(ranked))))
    K = len(g)
    cand = [ranked.candidates[int(i)] for i in ranked.candidate_index[:K]]
    model = hand_model or HandModel(g.hand)
    J = len(g.joint_names)
    if K:
        wp = compute_waypoints(model, g.T_table_wrist, g.q, waypoints)
        q, q_pre, q_sq, T_pre = wp.q_grasp, wp.q_pre, wp.q_squeeze, wp.T_pre
        lo, hi = waypoints.fingertip_ratio_min, waypoints.fingertip_ratio_max
        pre_ok = np.all(wp.open_move.ok(lo, hi), axis=1)
        sq_ok = np.all(wp.squeeze_move.ok(lo, hi), axis=1)
    else:
        q = q_pre = q_sq = np.zeros((0, J))
        T_pre = np.zeros((0, 4, 4))
        pre_ok = sq_ok = np.zeros(0, bool)
    point = (
        np.asarray(g.point, np.float64) if g.point is not None else np.array([c.ibs.T_table_ibs[:3, 3] for c in cand])
    ).reshape(K, 3)
    wrist = np.array([c.wrist_index for c in cand], np.int64)
    seed = seed_rows(observation, np.array([c.ibs.T_table_ibs[:3, 3] for c in cand]).reshape(K, 3))
    label, dist, names = assign_objects(observation, point, object_names)
    T_tc = None if observation.T_table_camera is None else np.asarray(observation.T_table_camera, np.float64)
    T_cw = None if T_tc is None else np.linalg.inv(T_tc) @ g.T_table_wrist
    fc = np.array([-np.inf if c.fc_score is None else c.fc_score for c in cand], np.float64)
    return Prediction(
        hand=g.hand,
        joint_names=tuple(g.joint_names),
        T_table_wrist=np.asarray(g.T_table_wrist, np.float64),
        T_camera_wrist=T_cw,
        T_table_camera=T_tc,
        q=np.asarray(q, np.float64),
        q_pregrasp=np.asarray(q_pre, np.float64),
        T_table_pregrasp=np.asarray(T_pre, np.float64),
        q_squeeze=np.asarray(q_sq, np.float64),
        energy=np.asarray(ranked.energy[:K], np.float64),
        point=point,
        seed_index=seed,
        wrist_index=wrist,
        object_label=label,
        object_distance_m=dist,
        target=names,
        fc_score=fc,
        candidates=cand,
        pregrasp_ok=pre_ok,
        squeeze_ok=sq_ok,
        timings=dict(timings or {}),
        n_candidates=len(ranked.candidates),
        n_valid=int(sum(bool(c.valid) for c in ranked.candidates)),
        source=observation.source,
        success_probability=None
        if ranked.success_probability is None
        else np.asarray(ranked.success_probability[:K], np.float64),
    )
