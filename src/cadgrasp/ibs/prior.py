"""A hand-template prior for the IBS model: where a typical grasp's hand sits in the IBS frame.

The IBS is the bisector between the hand and the scene, and in the IBS frame (origin at the grasp point, palm
axes) the hand is nearly fixed: over the 655 grasps of ``data/train`` the root's offset from the grasp point
varies by 1.0-1.3 cm (std per axis) and the joints around their mean. The bisector of the observed cloud and
one *mean hand* placed there already overlaps the true IBS (voxel IoU 0.147 on 96 ``data/test`` IBS, against
0.104 for the nearest training IBS and 0.014 for the first CPU-trained IBS model; ``docs/stage1.md``), so the
model is given what that bisector is made of, as extra condition channels (:func:`prior_channels`), and only has
to learn how the real hand and the occluded scene differ from it.

Distances are Chebyshev distances in voxels, from boolean dilations: cheap on any device, differentiable nowhere
that matters (the condition is data), capped at ``cap`` voxels.
"""

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt
from torch import Tensor

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.ibs.encoding import condition_grid
from cadgrasp.ibs.frame import ibs_frame, root_in_ibs
from cadgrasp.ibs.grid import IBSGrid
from cadgrasp.ibs.labels import IBSLabelConfig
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
    """(surface points (N, 3) [m] in the IBS frame, (N,) bool: on a thumb link) of the template hand: ``model`` at
    joints ``q`` [rad], root at ``root_in_ibs_m`` with the palm axes along the IBS axes."""
    if len(q) != model.spec.num_joints:
        raise ConfigError(
            "hand prior", "q", len(q), f"must list the {model.spec.num_joints} joints of {model.spec.name!r}"
        )
    T_ibs_root = np.linalg.inv(model.spec.T_root_palm_np)
    T_ibs_root[:3, 3] = root_in_ibs_m
    pts = sample_hand_point_sets(model, PointSetConfig(points_per_link=points_per_link))
    dt = pts.surface_points.dtype
    thumb = torch.isin(pts.surface_link, torch.tensor([model.link_index(n) for n in model.spec.thumb_links]))
    with torch.no_grad():
        poses = model.forward_kinematics(torch.tensor([q], dtype=dt), torch.tensor(T_ibs_root[None], dtype=dt))
        return transform_link_points(poses, pts.surface_points, pts.surface_link)[0], thumb


@lru_cache(maxsize=8)
def _template(
    hand: str, root: tuple[float, ...], q: tuple[float, ...], resolution: int, extent_m: float
) -> tuple[np.ndarray, np.ndarray]:
    H, thumb = template_hand_points(HandModel(hand, dtype=torch.float64), root, q)
    grid = IBSGrid(resolution, extent_m)
    return condition_grid(H.numpy(), np.eye(4), grid)[0], condition_grid(H[thumb].numpy(), np.eye(4), grid)[0]


def hand_template_grid(hand: str, root_in_ibs_m: tuple[float, ...], q: tuple[float, ...], grid: IBSGrid) -> np.ndarray:
    """(R, R, R) float32 occupancy of the template hand's collision surface (``hand`` at joints ``q`` [rad], root at
    ``root_in_ibs_m`` [m] with the palm axes along the IBS axes), voxelized as the observed cloud is."""
    return hand_template_grids(hand, root_in_ibs_m, q, grid)[0]


def hand_template_grids(
    hand: str, root_in_ibs_m: tuple[float, ...], q: tuple[float, ...], grid: IBSGrid
) -> tuple[np.ndarray, np.ndarray]:
    """(whole hand, thumb links): two (R, R, R) float32 occupancies of the template of :func:`hand_template_grid`."""
    root = tuple(float(x) for x in root_in_ibs_m)
    both = _template(hand, root, tuple(float(x) for x in q), grid.resolution, float(grid.extent_m))
    return both[0].copy(), both[1].copy()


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


@dataclass(frozen=True)
class TemplateBisectorConfig:
    """The template bisector's rule (:func:`template_bisector`): the IBS labeller's factors, on voxel grids."""

    contact_factor: float = IBSLabelConfig.contact_factor
    """Contact: surface voxels within this many voxels of the target and of the hand (the labeller's 1.5)."""
    thumb_factor: float = IBSLabelConfig.thumb_factor
    """Thumb contact: contact voxels within this many voxels of the thumb links (the labeller's 1.7)."""
    target_radius_m: float = 0.06
    """Stand-in for the unknown target object: the observed voxels within this radius of the grasp point [m]."""


def zero_crossing_voxels(D: np.ndarray) -> np.ndarray:
    """(R, R, R) bool: the voxels on the zero level of the field D, one voxel thick: a voxel where D = 0, or whose
    6-neighbour has the other sign and a |D| no smaller than its own (of the two voxels either side of a sign
    change, the one nearer the level). A voxelized surface as thin as the labeller's refined points give."""
    out = D == 0
    for axis in range(3):
        n = D.shape[axis]
        for a, b in ((slice(0, n - 1), slice(1, n)), (slice(1, n), slice(0, n - 1))):
            here, there = [slice(None)] * 3, [slice(None)] * 3
            here[axis], there[axis] = a, b
            d, e = D[tuple(here)], D[tuple(there)]
            out[tuple(here)] |= (np.sign(d) != np.sign(e)) & (np.abs(d) <= np.abs(e))
    return out


class TemplateFields(NamedTuple):
    """What :func:`template_bisector` needs of the template and the grid, constant per model: distances [voxels]
    between voxel centres to the nearest hand and thumb voxel (inf without any), and each centre's distance to
    the grasp point [m]; all (R, R, R)."""

    d_hand: np.ndarray
    d_thumb: np.ndarray
    radius_m: np.ndarray


def template_fields(hand_grid: np.ndarray, thumb_grid: np.ndarray, grid: IBSGrid) -> TemplateFields:
    """The :class:`TemplateFields` of a template's hand and thumb grids (R, R, R)."""
    hand, thumb = np.asarray(hand_grid) > 0, np.asarray(thumb_grid) > 0
    R = grid.resolution
    if hand.shape != (R, R, R) or thumb.shape != hand.shape:
        raise InputError(f"template grids must be ({R}, {R}, {R}), got {hand.shape} and {thumb.shape}")

    def distance(mask: np.ndarray) -> np.ndarray:
        return distance_transform_edt(~mask) if mask.any() else np.full(mask.shape, np.inf)

    c = grid.centres("cpu", torch.float64).numpy().reshape(R, R, R, 3)
    return TemplateFields(distance(hand), distance(thumb), np.linalg.norm(c, axis=-1))


@lru_cache(maxsize=8)
def _model_fields(
    hand: str, root: tuple[float, ...], q: tuple[float, ...], resolution: int, extent_m: float
) -> TemplateFields:
    fields = template_fields(*_template(hand, root, q, resolution, extent_m), IBSGrid(resolution, extent_m))
    for a in fields:
        a.setflags(write=False)  # shared by every caller of the cache
    return fields


def hand_template_fields(
    hand: str, root_in_ibs_m: tuple[float, ...], q: tuple[float, ...], grid: IBSGrid
) -> TemplateFields:
    """The :class:`TemplateFields` of the template of :func:`hand_template_grids`, computed once per template
    (read-only arrays: the IBS model's ``template`` sampler asks for them once per sample)."""
    root = tuple(float(x) for x in root_in_ibs_m)
    return _model_fields(hand, root, tuple(float(x) for x in q), grid.resolution, float(grid.extent_m))


def template_bisector(
    condition: np.ndarray,
    hand_grid: np.ndarray | TemplateFields,
    thumb_grid: np.ndarray | None,
    grid: IBSGrid,
    config: TemplateBisectorConfig | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The IBS of the template hand and the observed cloud, from grids alone: (occupancy, other-finger contact,
    thumb contact), each (R, R, R) bool, in the IBS frame.

    condition (R, R, R): the observed cloud's occupancy; hand_grid / thumb_grid (R, R, R): the template hand's and
    its thumb's (:func:`hand_template_grids`), or their :class:`TemplateFields` as ``hand_grid`` (``thumb_grid``
    None) to skip recomputing them. Surface: the zero crossings (:func:`zero_crossing_voxels`) of
    d_S - d_H, the Euclidean distances [voxels] between voxel centres (``scipy.ndimage``) to the nearest occupied
    cloud and hand voxel. Contacts as the labeller's rule (``cadgrasp.ibs.labels``), with the cloud's voxels
    within ``target_radius_m`` of the grasp point standing in for the target. ~10 ms on one core at 40^3, against
    ~0.7 s for the labeller on the points (its refinement); voxel IoU with the true IBS 0.114 against its 0.147 on
    24 ``data/test`` IBS (docs/stage1.md). Empty everywhere when the cloud or the hand is empty."""
    cfg = config or TemplateBisectorConfig()
    fields = hand_grid if isinstance(hand_grid, TemplateFields) else template_fields(hand_grid, thumb_grid, grid)
    scene = np.asarray(condition) > 0
    if scene.shape != fields.d_hand.shape:
        raise InputError(f"template_bisector needs a {fields.d_hand.shape} condition, got {scene.shape}")
    empty = np.zeros_like(scene)
    if not scene.any() or not np.isfinite(fields.d_hand).any():
        return empty, empty.copy(), empty.copy()
    occupied = zero_crossing_voxels(distance_transform_edt(~scene) - fields.d_hand)
    target = scene & (fields.radius_m < cfg.target_radius_m)
    if not target.any():
        return occupied, empty, empty.copy()
    contact = occupied & (distance_transform_edt(~target) < cfg.contact_factor) & (fields.d_hand < cfg.contact_factor)
    on_thumb = contact & (fields.d_thumb < cfg.thumb_factor)
    return occupied, contact & ~on_thumb, on_thumb
