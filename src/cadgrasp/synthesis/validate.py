"""Keep only grasp candidates that the simulator confirms, with DexGraspNet 2.0's extra filters.

Per candidate, in order (the first failing test names the rejection):
1. ``penetration``: the hand at the grasp pose penetrates the scene by ``penetration_max_m`` or more
   (exact MuJoCo geom distances, joints clamped);
2. the foundation evaluator in protocol mode (its reasons: ``pregrasp_collision``, ``unstable``,
   ``not_lifted``, ``dropped``);
3. ``pregrasp_clearance``: the pre-grasp clears the scene by ``pregrasp_clearance_min_m`` or less.
Kept grasps are also run in strict mode, whose verdict is recorded (not required).
"""

from dataclasses import asdict, dataclass

import numpy as np

from cadgrasp.sim_eval import EvalConfig, Evaluator
from cadgrasp.structures import GraspSet, Scene

REJECTIONS = ("penetration", "pregrasp_collision", "unstable", "not_lifted", "dropped", "pregrasp_clearance")


@dataclass(frozen=True)
class ValidationConfig:
    penetration_max_m: float = 0.002
    pregrasp_clearance_min_m: float = 0.0025
    protocol: EvalConfig = EvalConfig(mode="protocol")
    strict: EvalConfig = EvalConfig(mode="strict")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Validation:
    keep: np.ndarray
    """(N,) bool: passed every test."""
    reason: list[str | None]
    """Per candidate, None when kept, else one of REJECTIONS."""
    penetration_m: np.ndarray
    """(N,) depth of the deepest hand-scene penetration at the grasp pose (0 when apart) [m]."""
    pregrasp_clearance_m: np.ndarray
    """(N,) hand-scene distance at the pre-grasp, capped at 1 cm (nan when not simulated) [m]."""
    lift_height_m: np.ndarray
    """(N,) rise of the target object in protocol mode (nan when not simulated) [m]."""
    strict_success: np.ndarray
    """(N,) bool strict-mode verdict (False when not kept)."""
    strict_reason: list[str]
    """Per candidate, the strict-mode failure reason ("" on success or when not kept)."""
    simulated: int


class GraspValidator:
    """Validates candidates of one hand in one scene; reuse it for the scene's batches."""

    def __init__(self, scene: Scene, hand: str, config: ValidationConfig | None = None) -> None:
        self.cfg = config or ValidationConfig()
        self.protocol = Evaluator(scene, hand, self.cfg.protocol)
        self.strict = Evaluator(scene, hand, self.cfg.strict)

    def validate(self, grasps: GraspSet) -> Validation:
        n, cfg = len(grasps), self.cfg
        pen = np.array([max(0.0, -self.protocol.clearance(grasps.T_table_wrist[i], grasps.q[i])) for i in range(n)])
        reason: list[str | None] = ["penetration" if p >= cfg.penetration_max_m else None for p in pen]
        pre, lift = np.full(n, np.nan), np.full(n, np.nan)
        todo = [i for i in range(n) if reason[i] is None]
        if todo:
            res = self.protocol.evaluate(grasps.subset(todo))
            for i, rec in zip(todo, res.records):
                pre[i] = rec.pregrasp_clearance_m
                lift[i] = rec.lift_height_m.get(rec.target, np.nan) if rec.target else np.nan
                if not rec.success:
                    reason[i] = rec.reason
                elif rec.pregrasp_clearance_m <= cfg.pregrasp_clearance_min_m:
                    reason[i] = "pregrasp_clearance"
        keep = np.array([r is None for r in reason], dtype=bool)
        strict_ok, strict_reason = np.zeros(n, bool), [""] * n
        kept = np.flatnonzero(keep)
        if len(kept):
            for i, rec in zip(kept, self.strict.evaluate(grasps.subset(kept)).records):
                strict_ok[i], strict_reason[i] = rec.success, rec.reason or ""
        return Validation(keep, reason, pen, pre, lift, strict_ok, strict_reason, len(todo))
