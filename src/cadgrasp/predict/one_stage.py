"""The one-stage DexGraspNet 2.0-style baseline: scene network + wrist diffusion + joint head, argmax per view.

The same learned stage-1 models as CADGrasp (``cadgrasp.stage1.learned``) sample one wrist pose per seed with
the joint head's joints and a score (log p + graspness_scale * graspness); the baseline keeps the top-scoring
sample of the view (``OneStageConfig.per_view`` = 1, DexGraspNet 2.0's ``predict_dexterous.py``) and turns its
wrist pose and joints directly into a grasp. No IBS, no IBS ranking, no stage 2.

Frames. The wrist model works in the camera frame (camera' = camera at inference: no augmentation). Its
training targets (``cadgrasp.data.datasets.grasp_pose``) are, for a stored grasp (T_table_wrist, q):

    R_camera_ibs   = R_camera_table R_table_wrist R_root_palm      (the IBS / palm frame's rotation)
    t_camera_wrist = T_camera_table t_table_wrist                  (the hand ROOT's translation [m], not the palm's)
    joints         = q (the hand spec's joint order)

so the inverse, :func:`wrist_to_table`, is R_table_wrist = R_table_camera R_camera_ibs R_root_palm^T and
t_table_wrist = T_table_camera t_camera_wrist (``tests/test_one_stage.py`` checks the round trip stored grasp ->
dataset target -> pose vector -> this conversion). The joint head predicts the joints of the hand the wrist
model was trained on (LEAP for the shipped weights): it has no answer for another hand.
"""

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from jaxtyping import Float

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.geometry.transforms import transform_points
from cadgrasp.kinematics.registry import DEFAULT_HAND, get_hand
from cadgrasp.kinematics.spec import HandSpec
from cadgrasp.structures import GraspSet, Observation


def wrist_to_table(
    R_camera_ibs: Float[np.ndarray, "B 3 3"],
    t_camera_wrist: Float[np.ndarray, "B 3"],
    T_table_camera: np.ndarray,
    hand: str | HandSpec,
) -> Float[np.ndarray, "B 4 4"]:
    """(B, 4, 4) ``T_table_wrist`` (hand root pose) from the wrist model's outputs: ``R_camera_ibs`` (B, 3, 3) the
    IBS (palm) frame rotation and ``t_camera_wrist`` (B, 3) [m] the root translation, both in the camera frame of
    ``T_table_camera`` (4, 4). The inverse of the dataset's target rule (module docstring)."""
    spec = get_hand(hand) if isinstance(hand, str) else hand
    R = np.asarray(R_camera_ibs, dtype=np.float64)
    t = np.asarray(t_camera_wrist, dtype=np.float64)
    Tc = np.asarray(T_table_camera, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3) or t.shape != (R.shape[0], 3):
        raise InputError(
            f"wrist_to_table: R_camera_ibs must be (B, 3, 3) and t_camera_wrist (B, 3); got {R.shape} and {t.shape}"
        )
    if Tc.shape != (4, 4):
        raise InputError(f"wrist_to_table: T_table_camera must be (4, 4), got {Tc.shape}")
    out = np.tile(np.eye(4), (len(R), 1, 1))
    out[:, :3, :3] = Tc[:3, :3] @ R @ spec.T_root_palm_np[:3, :3].T
    out[:, :3, 3] = transform_points(Tc, t)
    return out


def grasps_from_wrist_samples(
    R_camera_ibs: Float[np.ndarray, "B 3 3"],
    t_camera_wrist: Float[np.ndarray, "B 3"],
    joints: np.ndarray,
    T_table_camera: np.ndarray,
    hand: str | HandSpec,
    score: Float[np.ndarray, " B"] | None = None,
    point_camera: Float[np.ndarray, "B 3"] | None = None,
) -> GraspSet:
    """A ``GraspSet`` (table frame) of B wrist samples: poses by :func:`wrist_to_table`, joints (B, J) [rad] in the
    hand's joint order as the joint head gives them (not clamped: the official baseline does not clamp either),
    optional scores (B,) and seed points (B, 3) [m] camera frame (stored as the grasps' points)."""
    spec = get_hand(hand) if isinstance(hand, str) else hand
    q = np.asarray(joints, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != spec.num_joints:
        raise InputError(
            f"the joint head gives {q.shape[-1] if q.ndim else 0} joints per sample but hand {spec.name!r} has "
            f"{spec.num_joints}; the one-stage baseline needs a wrist model trained on this hand's grasps"
        )
    T = wrist_to_table(R_camera_ibs, t_camera_wrist, T_table_camera, spec)
    if len(q) != len(T):
        raise InputError(f"{len(T)} wrist poses but {len(q)} joint vectors; pass one per sample")
    point = None if point_camera is None else transform_points(np.asarray(T_table_camera, float), point_camera)
    return GraspSet(
        spec.name,
        spec.joint_names,
        T,
        q,
        score=None if score is None else np.asarray(score, dtype=np.float64),
        target=None,
        point=point,
    )


@dataclass(frozen=True)
class OneStageConfig:
    """Settings of the one-stage baseline."""

    per_view: int = 1
    """Grasps kept per view, best score first (DexGraspNet 2.0: 1, the argmax)."""

    def __post_init__(self) -> None:
        if isinstance(self.per_view, bool) or not isinstance(self.per_view, int) or self.per_view < 1:
            raise ConfigError("OneStageConfig", "per_view", self.per_view, "must be an integer >= 1 (official 1)")


@dataclass
class OneStagePrediction:
    """The baseline's grasps for one observation, best first, and the seconds each stage took."""

    grasps: GraspSet
    """(per_view grasps at most) table frame, score = the wrist sample's score."""
    timings: dict[str, float] = field(default_factory=dict)
    """``scene_network``, ``wrist_sampling`` (from stage 1's ``last_timings`` when it reports them), ``total``."""


class OneStageBaseline:
    """Scene network + wrist diffusion + joint head, argmax per view (module docstring).

    ``stage1`` is a learned stage 1 (``cadgrasp.stage1.learned.LearnedStage1``) whose ``sample_wrists(observation)``
    returns every raw wrist sample of the view, table frame (R_table_ibs = R_table_camera R_camera_ibs and the
    root translation mapped the same way), with the joint head's joints and the scores."""

    def __init__(self, stage1: Any, hand: str = DEFAULT_HAND, config: OneStageConfig | None = None) -> None:
        self.stage1, self.cfg = stage1, config or OneStageConfig()
        self.spec = get_hand(hand)

    @classmethod
    def from_pretrained(
        cls,
        scene: str = "default",
        wrist: str = "default",
        ibs: str = "default",
        hand: str = DEFAULT_HAND,
        stage1_config: Any = None,
        config: OneStageConfig | None = None,
    ) -> "OneStageBaseline":
        """The baseline on the given (default: shipped) scene-network and wrist weights (``ibs`` is loaded by
        the learned stage 1 but never used here)."""
        from cadgrasp.stage1.learned import LearnedStage1

        return cls(LearnedStage1.from_pretrained(scene=scene, wrist=wrist, ibs=ibs, config=stage1_config), hand, config)

    def __call__(self, observation: Observation) -> OneStagePrediction:
        t0 = time.perf_counter()
        s = self.stage1.sample_wrists(observation)
        score = np.asarray(s.score, dtype=np.float64)
        order = np.argsort(-score, kind="stable")[: self.cfg.per_view]
        # the samples are in the table frame already: the conversion with the table as the "camera"
        grasps = grasps_from_wrist_samples(
            np.asarray(s.rotation, dtype=np.float64)[order],
            np.asarray(s.wrist_translation, dtype=np.float64)[order],
            np.asarray(s.joints, dtype=np.float64)[order],
            np.eye(4),
            self.spec,
            score=score[order],
            point_camera=np.asarray(s.point, dtype=np.float64)[order],
        )
        timings = {k: float(v) for k, v in (getattr(self.stage1, "last_timings", None) or {}).items()}
        timings["total"] = time.perf_counter() - t0
        return OneStagePrediction(grasps, timings)
