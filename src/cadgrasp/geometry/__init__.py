"""SE(3)/SO(3) helpers shared by every stage. Quaternions are MuJoCo's (w, x, y, z)."""

from cadgrasp.geometry.rotations import (
    axis_angle_to_matrix_torch,
    check_rotation,
    matrix_to_quat,
    quat_to_matrix,
    quat_to_matrix_torch,
)
from cadgrasp.geometry.transforms import invert_transform, make_transform, transform_points

__all__ = [
    "axis_angle_to_matrix_torch",
    "check_rotation",
    "invert_transform",
    "make_transform",
    "matrix_to_quat",
    "quat_to_matrix",
    "quat_to_matrix_torch",
    "transform_points",
]
