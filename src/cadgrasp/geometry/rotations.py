"""Rotation conversions in NumPy and PyTorch.

Convention: quaternions are (w, x, y, z), MuJoCo's order, and represent the
rotation R such that ``v_parent = R @ v_child``.
"""

import numpy as np
import torch
from torch import Tensor

from cadgrasp.errors import FormatError
from cadgrasp.units import MAX_GRASP_TRANSLATION_M, looks_like_millimetres, millimetres_message


def quat_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) quaternion (w, x, y, z), normalized here -> (..., 3, 3) rotation matrix."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> (4,) unit quaternion (w, x, y, z) with w >= 0."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return q if q[0] >= 0 else -q


def check_rotation(R: np.ndarray, what: str, tol: float = 1e-4) -> None:
    """Raise FormatError unless R is a finite proper rotation (R^T R = I, det = +1) within tol."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise FormatError(f"{what}: rotation must be a finite 3x3 matrix, got shape {R.shape}")
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > tol or np.linalg.det(R) < 0:
        raise FormatError(
            f"{what}: rotation is not orthonormal (max |R^T R - I| = {err:.2e}, "
            f"det = {np.linalg.det(R):.3f}); re-orthonormalize it (e.g. by SVD) before saving"
        )


def check_rigid(
    T: np.ndarray, where: str, tol: float = 1e-4, max_translation_m: float | None = MAX_GRASP_TRANSLATION_M
) -> np.ndarray:
    """(4, 4) float64 rigid transform [m], or a FormatError naming the fix: a finite 4x4 matrix with last row
    0 0 0 1, a proper rotation within ``tol`` (``check_rotation``) and a translation within ``max_translation_m``
    of the origin (farther: millimetres, ``cadgrasp.units``; None: unchecked). The one pose validator: grasp and
    view files call it as it is, the camera's inputs with their own tolerance and error type."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise FormatError(f"{where} must be a finite 4x4 matrix, got shape {T.shape}")
    if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-8:
        raise FormatError(f"{where}: a rigid transform's last row is [0, 0, 0, 1], got {T[3].tolist()}")
    check_rotation(T[:3, :3], where, tol)
    dist = float(np.linalg.norm(T[:3, 3]))
    if max_translation_m is not None and looks_like_millimetres(dist, max_translation_m):
        what = f"translation {T[:3, 3].tolist()} ({dist:.0f} units from the origin)"
        raise FormatError(millimetres_message(where, what, "write the translation in metres"))
    return T


def quat_to_matrix_torch(quat_wxyz: Tensor) -> Tensor:
    """(..., 4) quaternion (w, x, y, z) -> (..., 3, 3) rotation matrix (differentiable)."""
    q = quat_wxyz / quat_wxyz.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        -1,
    ).reshape(q.shape[:-1] + (3, 3))


def axis_angle_to_matrix_torch(axis: Tensor, angle: Tensor) -> Tensor:
    """Rodrigues' formula: unit axis (..., 3) and angle (...) [rad] -> (..., 3, 3)."""
    x, y, z = axis.unbind(-1)
    c, s = torch.cos(angle), torch.sin(angle)
    C = 1 - c
    return torch.stack(
        [
            c + x * x * C,
            x * y * C - z * s,
            x * z * C + y * s,
            y * x * C + z * s,
            c + y * y * C,
            y * z * C - x * s,
            z * x * C - y * s,
            z * y * C + x * s,
            c + z * z * C,
        ],
        -1,
    ).reshape(angle.shape + (3, 3))
