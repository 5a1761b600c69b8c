import mujoco
import numpy as np
import pytest
import torch

from cadgrasp.errors import FormatError
from cadgrasp.geometry import (
    axis_angle_to_matrix_torch,
    check_rotation,
    invert_transform,
    make_transform,
    matrix_to_quat,
    quat_to_matrix,
    quat_to_matrix_torch,
)


def _random_quats(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quat_to_matrix_matches_mujoco():
    for q in _random_quats(20):
        ref = np.zeros(9)
        mujoco.mju_quat2Mat(ref, q)
        np.testing.assert_allclose(quat_to_matrix(q), ref.reshape(3, 3), atol=1e-12)
        np.testing.assert_allclose(quat_to_matrix_torch(torch.tensor(q)).numpy(), ref.reshape(3, 3), atol=1e-12)


def test_quat_roundtrip_and_sign():
    for q in _random_quats(20, seed=1):
        q2 = matrix_to_quat(quat_to_matrix(q))
        assert q2[0] >= 0
        np.testing.assert_allclose(q2, q * np.sign(q[0]), atol=1e-9)


def test_axis_angle_is_a_rotation_about_the_axis():
    axis = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    R = axis_angle_to_matrix_torch(axis, torch.tensor([np.pi / 2], dtype=torch.float64))[0]
    np.testing.assert_allclose(R.numpy() @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    rng = np.random.default_rng(2)
    a = rng.normal(size=(8, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    Rs = axis_angle_to_matrix_torch(torch.tensor(a), torch.tensor(rng.uniform(-3, 3, 8))).numpy()
    for R, ax in zip(Rs, a):
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(R @ ax, ax, atol=1e-12)


def test_invert_transform_is_group_inverse():
    T = make_transform(quat_to_matrix(_random_quats(1)[0]), np.array([0.1, -0.2, 0.3]))
    np.testing.assert_allclose(invert_transform(T) @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(invert_transform(T), np.linalg.inv(T), atol=1e-12)


def test_check_rotation_rejects_bad_matrices():
    check_rotation(np.eye(3), "R")
    with pytest.raises(FormatError, match="not orthonormal"):
        check_rotation(np.diag([1.0, 1.0, 1.1]), "R")
    with pytest.raises(FormatError, match="not orthonormal"):
        check_rotation(np.diag([1.0, 1.0, -1.0]), "R")  # reflection
    with pytest.raises(FormatError, match="finite"):
        check_rotation(np.full((3, 3), np.nan), "R")


def test_one_pose_validator_names_each_fault():
    from cadgrasp.errors import FormatError
    from cadgrasp.geometry.rotations import check_rigid

    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.3]
    assert np.array_equal(check_rigid(T, "pose"), T)
    bad_row, skew, mm = T.copy(), T.copy(), T.copy()
    bad_row[3, 0] = 0.5
    skew[0, 1] = 0.2
    mm[:3, 3] = [100.0, 200.0, 300.0]
    for T_bad, words in ((bad_row, "last row"), (skew, "orthonormal"), (mm, "looks like millimetres")):
        with pytest.raises(FormatError, match=words):
            check_rigid(T_bad, "pose")
    assert check_rigid(mm, "pose", max_translation_m=None)[0, 3] == 100.0
    with pytest.raises(FormatError, match="4x4"):
        check_rigid(np.eye(3), "pose")


def test_evenly_spaced_indices_cover_the_range():
    from cadgrasp.geometry.sampling import evenly_spaced_indices

    np.testing.assert_array_equal(evenly_spaced_indices(10, 3), [0, 4, 9])  # round(4.5) = 4: NumPy rounds to even
    np.testing.assert_array_equal(evenly_spaced_indices(3, 8), [0, 1, 2])
    np.testing.assert_array_equal(evenly_spaced_indices(5, None), np.arange(5))
