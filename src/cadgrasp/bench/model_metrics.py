"""Offline metrics of the stage-1 models and the non-learned baselines they are compared with.

Pure functions on arrays, each tested against a slow obvious implementation (``tests/test_model_metrics.py``).
The benchmark that runs the models (``cadgrasp bench models``) feeds them; nothing here loads a model.

Metrics:

* objectness accuracy: fraction of cloud points whose predicted class (object / table) is right;
* graspness rank correlation: Spearman's rho between predicted and ground-truth graspness over the
  ground-truth object points of a view (ties get their average rank);
* wrist recall@k: a view counts when one of its top-k wrist samples lies within ``max_distance_m`` (2 cm)
  and ``max_angle_deg`` (15 deg) of a ground-truth grasp of the view (IBS frames: position = grasp point,
  rotation = ``R_camera_ibs``);
* wrist approach recall@k (a diagnostic beside it): the same with the angle between the approach axes (palm -z,
  the third column of ``R_camera_ibs``) in place of the full rotation, so the roll about the approach is free:
  with few ground-truth grasps per object the full-rotation test is met by almost nothing, and the approach is
  what decides which side of an object the IBS is generated on;
* IBS voxel IoU: |A & B| / |A | B| of the occupied voxels;
* contact F1 with a 1-voxel tolerance: precision = predicted contact voxels within ``tolerance`` voxels
  (Chebyshev distance) of a ground-truth one, recall = the converse, F1 their harmonic mean (1.0 when
  both are empty, 0.0 when exactly one is).

Baselines:

* objectness: the dominant plane of the cloud (RANSAC) is the table; points more than 1 cm off it are
  objects;
* graspness: seeded uniform random scores (expected rho 0);
* wrist: seeds uniform on the ground-truth object points, the approach (palm -z, the grasping side) along
  the camera ray through the seed (the hand comes from the viewpoint), random roll;
* IBS: the mean training IBS (per-voxel majority over the training grids) and the nearest training IBS by
  local scene (largest Jaccard overlap of the condition grids).
"""

import numpy as np
from scipy.ndimage import binary_dilation
from scipy.stats import rankdata

from cadgrasp.errors import InputError


def objectness_accuracy(pred: np.ndarray, gt: np.ndarray) -> float:
    """Fraction of points (N,) whose predicted label (bool or 0/1) equals the ground truth (N,)."""
    pred, gt = np.asarray(pred).astype(bool), np.asarray(gt).astype(bool)
    if pred.shape != gt.shape or pred.size == 0:
        raise InputError(f"objectness_accuracy: need two equal, non-empty label arrays, got {pred.shape}, {gt.shape}")
    return float(np.mean(pred == gt))


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation of (N,) a and b (average ranks for ties); nan when either is constant."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or a.ndim != 1:
        raise InputError(f"spearman: need two equal 1-D arrays, got {a.shape}, {b.shape}")
    if len(a) < 2:
        return float("nan")
    ra, rb = rankdata(a), rankdata(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = np.sqrt((ra @ ra) * (rb @ rb))
    return float(ra @ rb / den) if den > 0 else float("nan")


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray | float:
    """(...,) geodesic angle [deg] between rotations R_a (..., 3, 3) and R_b (..., 3, 3) (a float for one pair)."""
    c = (np.einsum("...ij,...ij->...", R_a, R_b) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def approach_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray | float:
    """(...,) angle [deg] between the approach axes (third columns, palm z) of R_a and R_b (..., 3, 3)."""
    c = np.einsum("...i,...i->...", R_a[..., :, 2], R_b[..., :, 2])
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def wrist_hits(
    p_pred: np.ndarray,
    R_pred: np.ndarray,
    p_gt: np.ndarray,
    R_gt: np.ndarray,
    max_distance_m: float = 0.02,
    max_angle_deg: float = 15.0,
    approach_only: bool = False,
) -> np.ndarray:
    """(K,) bool: sample k (position p_pred (K, 3) [m], rotation R_pred (K, 3, 3), one frame) lies within
    ``max_distance_m`` and ``max_angle_deg`` of at least one ground-truth frame (p_gt (G, 3), R_gt (G, 3, 3));
    ``approach_only``: the angle between approach axes (:func:`approach_angle_deg`) instead of the rotations'."""
    if len(p_gt) == 0 or len(p_pred) == 0:
        return np.zeros(len(p_pred), bool)
    dist = np.linalg.norm(p_pred[:, None] - p_gt[None], axis=-1)
    angle = approach_angle_deg if approach_only else rotation_angle_deg
    ang = angle(R_pred[:, None], R_gt[None])
    return np.any((dist <= max_distance_m) & (ang <= max_angle_deg), axis=1)


def recall_at_k(hits_per_view: list[np.ndarray], k: int) -> float:
    """Fraction of views whose first k samples (ordered best first) hold a hit; views are (K_v,) bool."""
    if not hits_per_view:
        return float("nan")
    return float(np.mean([bool(np.any(h[:k])) for h in hits_per_view]))


def voxel_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two boolean grids of one shape; 1.0 when both are empty."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise InputError(f"voxel_iou: grids differ in shape: {a.shape} vs {b.shape}")
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b) / union)


def contact_f1(pred: np.ndarray, gt: np.ndarray, tolerance: int = 1) -> float:
    """F1 of boolean contact grids with a ``tolerance``-voxel (Chebyshev) match radius (see module doc)."""
    pred, gt = np.asarray(pred, bool), np.asarray(gt, bool)
    if pred.shape != gt.shape:
        raise InputError(f"contact_f1: grids differ in shape: {pred.shape} vs {gt.shape}")
    n_pred, n_gt = np.count_nonzero(pred), np.count_nonzero(gt)
    if n_pred == 0 and n_gt == 0:
        return 1.0
    if n_pred == 0 or n_gt == 0:
        return 0.0
    cube = np.ones((3,) * pred.ndim, bool)
    near_gt = binary_dilation(gt, cube, iterations=tolerance) if tolerance > 0 else gt
    near_pred = binary_dilation(pred, cube, iterations=tolerance) if tolerance > 0 else pred
    precision = np.count_nonzero(pred & near_gt) / n_pred
    recall = np.count_nonzero(gt & near_pred) / n_gt
    return 0.0 if precision + recall == 0 else float(2 * precision * recall / (precision + recall))


# ----------------------------------------------------------------------------------------- baselines


def plane_objectness(
    points: np.ndarray, rng: np.random.Generator, iterations: int = 200, inlier_m: float = 0.01
) -> np.ndarray:
    """(N,) bool object labels for a cloud (N, 3) [m]: RANSAC's dominant plane (inliers within
    ``inlier_m``) is the table, everything farther than ``inlier_m`` from it is an object."""
    pts = np.asarray(points, float)
    if len(pts) < 3:
        raise InputError("plane_objectness: need at least 3 points")
    best, best_n = None, -1
    for _ in range(iterations):
        a, b, c = pts[rng.choice(len(pts), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n /= norm
        count = np.count_nonzero(np.abs((pts - a) @ n) <= inlier_m)
        if count > best_n:
            best, best_n = (a, n), count
    if best is None:
        return np.ones(len(pts), bool)
    a, n = best
    return np.abs((pts - a) @ n) > inlier_m


def random_graspness(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,) uniform random graspness scores."""
    return rng.uniform(size=n)


def camera_ray_frames(seed_points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(S, 3, 3) IBS-frame (palm-frame) rotations in the camera frame for seeds (S, 3) [m]: the approach
    axis palm -z along the camera ray through the seed (so z, the back of the hand, points to the camera),
    and a uniformly random roll about it."""
    z = -seed_points / np.linalg.norm(seed_points, axis=1, keepdims=True)
    helper = np.where(np.abs(z[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    roll = rng.uniform(0, 2 * np.pi, len(z))[:, None]
    x, y = np.cos(roll) * x + np.sin(roll) * y, -np.sin(roll) * x + np.cos(roll) * y
    return np.stack([x, y, z], axis=-1)


def mean_grid(grids: np.ndarray) -> np.ndarray:
    """Per-voxel majority (> half) of boolean grids (M, ...)."""
    grids = np.asarray(grids, bool)
    if len(grids) == 0:
        raise InputError("mean_grid: no training grids")
    return grids.mean(axis=0) > 0.5


def nearest_by_condition(query: np.ndarray, conditions: np.ndarray) -> int:
    """Index of the training condition grid (M, ...) bool with the largest Jaccard overlap with ``query``
    (...) bool; the first on ties."""
    q = np.asarray(query, bool).reshape(-1)
    c = np.asarray(conditions, bool).reshape(len(conditions), -1)
    if len(c) == 0:
        raise InputError("nearest_by_condition: no training grids")
    inter = (c & q).sum(1)
    union = (c | q).sum(1)
    jac = np.where(union > 0, inter / np.maximum(union, 1), 1.0)
    return int(np.argmax(jac))


def roc_auc(score: np.ndarray, label: np.ndarray) -> float | None:
    """Area under the ROC curve (the Mann-Whitney statistic on average ranks: ties count half); None with one class."""
    label = np.asarray(label).astype(bool)
    n1, n0 = int(label.sum()), int((~label).sum())
    if not n1 or not n0:
        return None
    return float((rankdata(score)[label].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def calibration(prob: np.ndarray, label: np.ndarray, bins: int = 10) -> dict:
    """Brier score, expected calibration error and the reliability table (equal-width bins) of probabilities."""
    label = np.asarray(label).astype(float)
    edges = np.linspace(0, 1, bins + 1)
    which = np.clip(np.digitize(prob, edges[1:-1]), 0, bins - 1)
    table, ece = [], 0.0
    for b in range(bins):
        m = which == b
        if m.any():
            conf, acc = float(prob[m].mean()), float(label[m].mean())
            ece += m.mean() * abs(conf - acc)
            table.append({"bin": [float(edges[b]), float(edges[b + 1])], "n": int(m.sum()), "predicted": conf,
                          "observed": acc})  # fmt: skip
    return {"brier": float(np.mean((prob - label) ** 2)), "ece": float(ece), "reliability": table}
