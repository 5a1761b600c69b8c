"""Offline model metrics and baselines (cadgrasp.bench.model_metrics) against slow, obvious versions."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cadgrasp.bench import model_metrics as mm
from cadgrasp.errors import InputError


def _slow_spearman(a, b):
    def ranks(x):
        r = np.empty(len(x))
        for i, v in enumerate(x):  # average rank of ties, 1-based
            r[i] = np.sum(x < v) + (np.sum(x == v) + 1) / 2
        return r

    ra, rb = ranks(a), ranks(b)
    return np.corrcoef(ra, rb)[0, 1]


def test_spearman_matches_the_definition_with_ties():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 5, 40).astype(float)
    b = a + rng.normal(0, 1.5, 40)
    assert mm.spearman(a, b) == pytest.approx(_slow_spearman(a, b), abs=1e-12)
    assert mm.spearman(a, a) == pytest.approx(1.0)
    assert mm.spearman(a, -a) == pytest.approx(-1.0)
    assert np.isnan(mm.spearman(np.ones(5), np.arange(5.0)))


def _slow_f1(pred, gt, tol):
    P, G = np.argwhere(pred), np.argwhere(gt)
    if len(P) == 0 and len(G) == 0:
        return 1.0
    if len(P) == 0 or len(G) == 0:
        return 0.0
    prec = np.mean([any(np.max(np.abs(p - g)) <= tol for g in G) for p in P])
    rec = np.mean([any(np.max(np.abs(p - g)) <= tol for p in P) for g in G])
    return 0.0 if prec + rec == 0 else 2 * prec * rec / (prec + rec)


@pytest.mark.parametrize("tol", [0, 1, 2])
def test_contact_f1_matches_a_brute_force_match(tol):
    rng = np.random.default_rng(tol)
    for _ in range(5):
        pred, gt = rng.uniform(size=(8, 8, 8)) < 0.05, rng.uniform(size=(8, 8, 8)) < 0.05
        assert mm.contact_f1(pred, gt, tol) == pytest.approx(_slow_f1(pred, gt, tol))
    empty = np.zeros((4, 4, 4), bool)
    one = empty.copy()
    one[1, 1, 1] = True
    assert mm.contact_f1(empty, empty) == 1.0 and mm.contact_f1(one, empty) == 0.0
    shifted = np.roll(one, 1, axis=0)
    assert mm.contact_f1(shifted, one, 1) == 1.0 and mm.contact_f1(shifted, one, 0) == 0.0


def test_voxel_iou_and_objectness_accuracy():
    a = np.zeros((3, 3, 3), bool)
    b = a.copy()
    a[0, 0, :2] = True
    b[0, 0, 1:] = True
    assert mm.voxel_iou(a, b) == pytest.approx(1 / 3)
    assert mm.voxel_iou(a & False, b & False) == 1.0
    assert mm.objectness_accuracy(np.array([1, 0, 1, 1]), np.array([1, 1, 1, 0])) == 0.5
    with pytest.raises(InputError):
        mm.voxel_iou(a, b[0])
    with pytest.raises(InputError):
        mm.objectness_accuracy(np.array([]), np.array([]))


def test_wrist_hits_use_both_thresholds_and_recall_counts_views():
    R = Rotation.random(3, random_state=1).as_matrix()
    p = np.array([[0, 0, 0.5], [0.1, 0, 0.5], [0, 0.1, 0.5]])
    turn = Rotation.from_rotvec([0, 0, np.radians(10)]).as_matrix()
    far_turn = Rotation.from_rotvec([0, 0, np.radians(20)]).as_matrix()
    pred_p = np.array([[0.015, 0, 0.5], [0.1, 0.03, 0.5], [0, 0.1, 0.5]])
    pred_R = np.stack([R[0] @ turn, R[1], R[2] @ far_turn])
    hits = mm.wrist_hits(pred_p, pred_R, p, R)
    assert hits.tolist() == [True, False, False]  # 1.5 cm / 10 deg; 3 cm; 20 deg
    slow = [
        any(np.linalg.norm(pp - g) <= 0.02 and mm.rotation_angle_deg(rr, gr) <= 15 for g, gr in zip(p, R))
        for pp, rr in zip(pred_p, pred_R)
    ]
    assert hits.tolist() == slow
    assert mm.recall_at_k([np.array([False, True]), np.array([True, False])], 1) == 0.5
    assert mm.recall_at_k([np.array([False, True]), np.array([True, False])], 5) == 1.0
    assert mm.wrist_hits(pred_p, pred_R, p[:0], R[:0]).tolist() == [False] * 3


def test_approach_recall_ignores_the_roll_about_the_approach_axis():
    R = Rotation.random(2, random_state=3).as_matrix()
    p = np.array([[0, 0, 0.5], [0.1, 0, 0.5]])
    roll = Rotation.from_rotvec([0, 0, np.radians(90)]).as_matrix()  # about the palm's own z: the approach stays
    tilt = Rotation.from_rotvec([np.radians(20), 0, 0]).as_matrix()  # tilts the approach by 20 deg
    pred_R = np.stack([R[0] @ roll, R[1] @ tilt])
    assert mm.wrist_hits(p, pred_R, p, R).tolist() == [False, False]
    assert mm.wrist_hits(p, pred_R, p, R, approach_only=True).tolist() == [True, False]
    # against the obvious formula: the angle between the third columns
    a = mm.approach_angle_deg(pred_R, R)
    slow = [np.degrees(np.arccos(np.clip(pr[:, 2] @ r[:, 2], -1, 1))) for pr, r in zip(pred_R, R)]
    assert np.allclose(a, slow, atol=1e-6) and abs(a[1] - 20) < 1e-6


def test_plane_objectness_finds_the_table():
    rng = np.random.default_rng(0)
    table = np.c_[rng.uniform(-0.3, 0.3, (2000, 2)), rng.normal(0, 0.001, 2000)]
    box = np.c_[rng.uniform(-0.05, 0.05, (300, 2)), rng.uniform(0.02, 0.1, 300)]
    pts = np.r_[table, box] @ Rotation.from_euler("x", 120, degrees=True).as_matrix().T + [0, 0, 0.7]
    lab = mm.plane_objectness(pts, np.random.default_rng(1))
    assert lab[:2000].mean() < 0.01 and lab[2000:].mean() > 0.99


def test_camera_ray_frames_are_rotations_facing_the_camera():
    seeds = np.random.default_rng(0).uniform(-0.2, 0.2, (20, 3)) + [0, 0, 0.8]
    R = mm.camera_ray_frames(seeds, np.random.default_rng(1))
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)
    ray = seeds / np.linalg.norm(seeds, axis=1, keepdims=True)
    assert np.allclose(np.einsum("ni,ni->n", R[:, :, 2], -ray), 1.0)  # palm z (back of the hand) to the camera


def test_mean_and_nearest_grid_baselines():
    grids = np.zeros((3, 2, 2, 2), bool)
    grids[:2, 0, 0, 0] = True
    grids[2, 1, 1, 1] = True
    assert mm.mean_grid(grids).sum() == 1 and mm.mean_grid(grids)[0, 0, 0]
    q = np.zeros((2, 2, 2), bool)
    q[1, 1, 1] = True
    assert mm.nearest_by_condition(q, grids) == 2
    slow = max(
        range(3), key=lambda i: (np.sum(grids[i] & q) / max(np.sum(grids[i] | q), 1), -i)
    )  # brute force, first on ties
    assert mm.nearest_by_condition(q, grids) == slow
