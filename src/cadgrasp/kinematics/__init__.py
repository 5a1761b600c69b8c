"""The differentiable hand: specs registry, MJCF loading, batched torch FK and point sets."""

from cadgrasp.kinematics.hand_model import HandModel, rotate_link_vectors, transform_link_points
from cadgrasp.kinematics.mjcf import load_hand_model, load_hand_spec
from cadgrasp.kinematics.point_sets import HandPointSets, PointSetConfig, sample_hand_point_sets
from cadgrasp.kinematics.registry import get_hand, list_hands, register_hand
from cadgrasp.kinematics.spec import ActuatorGains, Fingertip, HandSpec

__all__ = [
    "ActuatorGains",
    "Fingertip",
    "HandModel",
    "HandPointSets",
    "HandSpec",
    "PointSetConfig",
    "get_hand",
    "list_hands",
    "load_hand_model",
    "load_hand_spec",
    "register_hand",
    "rotate_link_vectors",
    "sample_hand_point_sets",
    "transform_link_points",
]
