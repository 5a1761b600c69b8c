"""The IBS (canonical) frame of a grasp: origin at the grasp point p, axes = the palm rotation.

``T_table_ibs = [R_table_palm | p]``. For LEAP the palm frame has the root's rotation, so this is the
official frame ([R_wrist | p]); for other hands the palm alignment (``HandSpec.T_root_palm``) makes the
frame, and so stored IBS, hand-agnostic. The hand root sits at ``R^T (t - p)`` (rotation
``R^T R_root``) in this frame.
"""

import numpy as np

from cadgrasp.geometry.transforms import invert_transform
from cadgrasp.kinematics.spec import HandSpec


def ibs_frame(T_table_wrist: np.ndarray, point: np.ndarray, hand: HandSpec) -> np.ndarray:
    """(..., 4, 4) ``T_table_ibs`` from wrist (root) poses (..., 4, 4) and grasp points (..., 3)."""
    T = np.array(T_table_wrist, dtype=np.float64, copy=True)
    T[..., :3, :3] = T[..., :3, :3] @ hand.T_root_palm_np[:3, :3]
    T[..., :3, 3] = point
    return T


def table_to_ibs(points_table: np.ndarray, T_table_ibs: np.ndarray) -> np.ndarray:
    T = invert_transform(T_table_ibs)
    return points_table @ T[:3, :3].T + T[:3, 3]


def ibs_to_table(points_ibs: np.ndarray, T_table_ibs: np.ndarray) -> np.ndarray:
    return points_ibs @ T_table_ibs[:3, :3].T + T_table_ibs[:3, 3]


def camera_to_ibs(points_camera: np.ndarray, T_table_camera: np.ndarray, T_table_ibs: np.ndarray) -> np.ndarray:
    T = invert_transform(T_table_ibs) @ T_table_camera
    return points_camera @ T[:3, :3].T + T[:3, 3]


def root_in_ibs(T_table_wrist: np.ndarray, T_table_ibs: np.ndarray) -> np.ndarray:
    """``T_ibs_root``: the hand root pose in the IBS frame."""
    return invert_transform(T_table_ibs) @ T_table_wrist
