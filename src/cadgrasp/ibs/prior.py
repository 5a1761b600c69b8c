"""A hand-template prior for the IBS model: where a typical grasp's hand sits in the IBS frame.

The IBS is the bisector between the hand and the scene, and in the IBS frame (origin at the grasp point, palm
axes) the hand is nearly fixed: over the 655 grasps of ``data/train`` the root's offset from the grasp point
varies by 1.0-1.3 cm (std per axis) and the joints around their mean. The bisector of the observed cloud and
one *mean hand* placed there already overlaps the true IBS (voxel IoU 0.147 on 96 ``data/test`` IBS, against
0.104 for the nearest training IBS and 0.014 for the CPU-trained model of stop 23; ``docs/stage1.md``), so the
model is given what that bisector is made of, as extra condition channels (:func:`prior_channels`), and only has
to learn how the real hand and the occluded scene differ from it.

Distances are Chebyshev distances in voxels, from boolean dilations: cheap on any device, differentiable nowhere
that matters (the condition is data), capped at ``cap`` voxels.
"""

from functools import lru_cache

import numpy as np
import torch
from torch import Tensor

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.ibs.encoding import condition_grid
from cadgrasp.ibs.frame import ibs_frame, root_in_ibs
from cadgrasp.ibs.grid import IBSGrid
from cadgrasp.kinematics.hand_model import HandModel, transform_link_points
from cadgrasp.kinematics.point_sets import PointSetConfig, sample_hand_point_sets
from cadgrasp.structures import GraspSet

LEAP_MEAN_ROOT_IN_IBS_M = (0.0001, 0.0329, 0.0824)
"""Median root position of ``data/train``'s 655 LEAP grasps in their IBS frames [m] (2026-12-20)."""
LEAP_MEAN_Q = (0.346, 0.303, 0.388, 0.426, 0.331, -0.067, 0.425, 0.481, 0.278, -0.389, 0.327, 0.382)
LEAP_MEAN_Q += (1.626, 0.276, 0.523, 0.267)
"""Mean joints [rad] of the same grasps, in the LEAP spec's joint order (if, mf, rf: mcp, rot, pip, dip; th)."""


def mean_hand_in_ibs(grasps: list[GraspSet], hand: HandModel) -> tuple[np.ndarray, np.ndarray]:
    """(root position (3,) [m] in the IBS frame, joints (J,) [rad]) of the typical grasp of ``grasps``: the median
    root offset and the mean joints over all their grasps (each needs its grasp ``point``)."""
    roots, qs = [], []
    for g in grasps:
        if g.point is None:
            raise InputError("the hand prior needs grasp points (`point`); grasp files of `cadgrasp synth` store them")
        T = ibs_frame(g.T_table_wrist, g.point, hand.spec)
        roots.append(root_in_ibs(g.T_table_wrist, T)[:, :3, 3])
        qs.append(np.asarray(g.q, dtype=np.float64))
    return np.median(np.concatenate(roots), axis=0), np.concatenate(qs).mean(axis=0)


def template_hand_points(
    model: HandModel, root_in_ibs_m: tuple[float, ...], q: tuple[float, ...], points_per_link: int = 600
) -> tuple[Tensor, Tensor]:
    """(surface points (N, 3) [m] in the IBS frame, their link indices (N,)) of the template hand: ``model`` at
    joints ``q`` [rad], root at ``root_in_ibs_m`` with the palm axes along the IBS axes."""
    if len(q) != model.spec.num_joints:
        raise ConfigError(
            "hand prior", "q", len(q), f"must list the {model.spec.num_joints} joints of {model.spec.name!r}"
        )
    T_ibs_root = np.linalg.inv(model.spec.T_root_palm_np)
    T_ibs_root[:3, 3] = root_in_ibs_m
    pts = sample_hand_point_sets(model, PointSetConfig(points_per_link=points_per_link))
    dt = pts.surface_points.dtype
    with torch.no_grad():
        poses = model.forward_kinematics(torch.tensor([q], dtype=dt), torch.tensor(T_ibs_root[None], dtype=dt))
        return transform_link_points(poses, pts.surface_points, pts.surface_link)[0], pts.surface_link


@lru_cache(maxsize=8)
def _template(hand: str, root: tuple[float, ...], q: tuple[float, ...], resolution: int, extent_m: float) -> np.ndarray:
    H, _ = template_hand_points(HandModel(hand, dtype=torch.float64), root, q)
    return condition_grid(H.numpy(), np.eye(4), IBSGrid(resolution, extent_m))[0]


def hand_template_grid(hand: str, root_in_ibs_m: tuple[float, ...], q: tuple[float, ...], grid: IBSGrid) -> np.ndarray:
    """(R, R, R) float32 occupancy of the template hand's collision surface (``hand`` at joints ``q`` [rad], root at
    ``root_in_ibs_m`` [m] with the palm axes along the IBS axes), voxelized as the observed cloud is."""
    root = tuple(float(x) for x in root_in_ibs_m)
    return _template(hand, root, tuple(float(x) for x in q), grid.resolution, float(grid.extent_m)).copy()


def _dilate(mask: Tensor) -> Tensor:
    """One Chebyshev step of a boolean (..., R, R, R) mask: the 3x3x3 neighbourhood as three 3-wide passes."""
    for axis in (-3, -2, -1):
        n = mask.shape[axis]
        out = mask.clone()
        out.narrow(axis, 1, n - 1).logical_or_(mask.narrow(axis, 0, n - 1))
        out.narrow(axis, 0, n - 1).logical_or_(mask.narrow(axis, 1, n - 1))
        mask = out
    return mask


def chebyshev_distance(occupancy: Tensor, cap: int) -> Tensor:
    """(B, 1, R, R, R) -> same shape: distance in voxels (Chebyshev) from each voxel to the nearest voxel > 0,
    ``cap`` where none is closer than ``cap``. Boolean shifts, not max-pools: 10-20x faster on the CPU."""
    cur = occupancy > 0
    d = torch.where(cur, 0.0, float(cap)).to(occupancy.dtype)
    for k in range(1, cap):
        cur = _dilate(cur)
        d = torch.minimum(d, torch.where(cur, float(k), float(cap)).to(d.dtype))
    return d


PRIOR_CHANNELS = 3
"""Channels :func:`prior_channels` adds to the occupancy condition."""


def hand_distance(hand_grid: Tensor, cap: int) -> Tensor:
    """The template hand's channel of :func:`prior_channels`: (R, R, R) grid -> (1, 1, R, R, R) d_H / cap (constant
    per model: compute it once)."""
    return chebyshev_distance(hand_grid[None, None], cap) / cap


def prior_channels(condition: Tensor, d_hand: Tensor, cap: int) -> Tensor:
    """Condition (B, 1, R, R, R) in {0, 1} + the template's :func:`hand_distance` (1, 1, R, R, R) -> (B, 1 + 3, R,
    R, R): the occupancy, the scene's distance d_S / cap, the template hand's d_H / cap, and (d_S - d_H) / cap,
    whose zero level set is the template bisector (all distances Chebyshev, in voxels, capped at ``cap``)."""
    d_s = chebyshev_distance(condition, cap) / cap
    d_h = d_hand.to(condition).expand(condition.shape[0], -1, -1, -1, -1)
    return torch.cat([condition, d_s, d_h, d_s - d_h], 1)
