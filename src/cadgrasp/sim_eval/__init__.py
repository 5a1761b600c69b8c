"""MuJoCo grasp evaluator mirroring the DexGraspNet 2.0 lift protocol (the only judge of success)."""

from cadgrasp.sim_eval.config import EvalConfig, eval_settings
from cadgrasp.sim_eval.evaluator import REASONS, EvalResult, Evaluator, GraspRecord, evaluate_grasps
from cadgrasp.sim_eval.hold import HoldCheck, check_hold
from cadgrasp.sim_eval.waypoints import (
    FingertipMove,
    Waypoints,
    compute_waypoints,
    move_fingertips,
    solve_fingertip_moves,
)
from cadgrasp.sim_eval.world import HAND_PARTS, EvalWorld, build_world

__all__ = [
    "HAND_PARTS",
    "FingertipMove",
    "HoldCheck",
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
    "move_fingertips",
]
