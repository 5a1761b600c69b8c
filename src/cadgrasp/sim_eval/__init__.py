"""MuJoCo grasp evaluator mirroring the DexGraspNet 2.0 lift protocol (the only judge of success)."""

from cadgrasp.sim_eval.config import GENTLE_EFFORT_SCALE, EvalConfig, eval_settings, gentle_squeeze, legacy_rules
from cadgrasp.sim_eval.evaluator import REASONS, EvalResult, Evaluator, GraspRecord, evaluate_grasps
from cadgrasp.sim_eval.hold import HoldCheck, check_hold
from cadgrasp.sim_eval.pose_check import PoseCheck
from cadgrasp.sim_eval.waypoints import (
    FingertipMove,
    Waypoints,
    compute_waypoints,
    move_fingertips,
    solve_fingertip_moves,
)
from cadgrasp.sim_eval.world import HAND_PARTS, EvalWorld, build_world

__all__ = [
    "GENTLE_EFFORT_SCALE",
    "gentle_squeeze",
    "HAND_PARTS",
    "FingertipMove",
    "HoldCheck",
    "PoseCheck",
    "check_hold",
    "solve_fingertip_moves",
    "REASONS",
    "EvalConfig",
    "EvalResult",
    "EvalWorld",
    "Evaluator",
    "GraspRecord",
    "Waypoints",
    "build_world",
    "compute_waypoints",
    "eval_settings",
    "evaluate_grasps",
    "legacy_rules",
    "move_fingertips",
]
