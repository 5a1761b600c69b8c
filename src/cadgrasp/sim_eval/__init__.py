"""MuJoCo grasp evaluator mirroring the DexGraspNet 2.0 lift protocol (the only judge of success)."""

from cadgrasp.sim_eval.config import EvalConfig
from cadgrasp.sim_eval.evaluator import REASONS, EvalResult, Evaluator, GraspRecord, evaluate_grasps
from cadgrasp.sim_eval.waypoints import Waypoints, compute_waypoints, move_fingertips
from cadgrasp.sim_eval.world import EvalWorld, build_world

__all__ = [
    "REASONS",
    "EvalConfig",
    "EvalResult",
    "EvalWorld",
    "Evaluator",
    "GraspRecord",
    "Waypoints",
    "build_world",
    "compute_waypoints",
    "evaluate_grasps",
    "move_fingertips",
]
