"""Stage-2 energies on batched tensors (B particles). Each returns (B,).

As the official implementation (official section 6), where it differs from the paper:
* distances are Euclidean, not squared; sums per particle;
* contact: 80 x (IBS other-finger contacts -> nearest finger palmar point) + 2 x (finger palmar points ->
  nearest other contact) + 100 x (IBS thumb contacts -> nearest thumb palmar point) (the paper lists
  80 for the thumb and 100 for the others; the code, which produced the numbers, the reverse);
* IBS penetration: mean over hand surface points of relu(-(p - p*) . n*), p* the nearest IBS surface
  point and n* its unit normal pointing to the hand side; the displacement is not normalized.
Table penetration (not in the official code or the paper): sum over hand surface points of
relu(margin - height above the table plane). The IBS between hand and scene should keep the hand off the table
by itself; a learned IBS that is wrong there put a third of the benchmark's hands into the table (docs/optimize.md).
Observed-surface penetration (not official either): hand points within a thin shell behind the observed single-view
surface pay their depth; a weak learned IBS let the hand into the objects it should wrap.
Self-penetration uses cadgrasp's keypoint spheres: sum over pairs on non-adjacent links of
relu(r_i + r_j - |k_i - k_j|) (the official code sums relu(0.025 - d) over 19 hand-picked keypoints).
"""

import torch
from jaxtyping import Float
from torch import Tensor

from cadgrasp.geometry.rot6d import rot6d_to_matrix


def _argmin(D: Tensor, dim: int) -> Tensor:
    """``D.min(dim).indices`` (the first of equal entries; a NaN wins, as in torch). On the CPU through NumPy,
    whose argmin was 3-6x faster than torch's min with indices on the contact term's (5, 337, 80) distances."""
    if D.device.type == "cpu":
        return torch.from_numpy(D.detach().numpy().argmin(dim))
    return D.min(dim).indices


def _nearest(a: Tensor, b: Tensor) -> tuple[Tensor, Tensor]:
    """Exact distance from each point of a (B, Na, 3) to its nearest point of b (B, Nb, 3), and its index.

    The index is found with the fast matrix-product distance (no gradient needed: it is piecewise
    constant); the distance itself is recomputed exactly, so values and gradients are precise.
    """
    with torch.no_grad():
        j = _argmin(torch.cdist(a, b), -1)  # (B, Na)
    return _distance_to(a, b, j), j


def _distance_to(a: Tensor, b: Tensor, j: Tensor) -> Tensor:
    """(B, Na) exact distance from each point of a (B, Na, 3) to point j (B, Na) long of b (B, Nb, 3)."""
    return (a - torch.gather(b, 1, j.unsqueeze(-1).expand(-1, -1, 3))).norm(dim=-1)


def _height_above(points: Tensor, ibs_points: Tensor, ibs_normals: Tensor, j: Tensor) -> Tensor:
    """(B, N) signed height [m] of points (B, N, 3) over their IBS point j (B, N) long along its normal (to the hand
    side): (p - p*) . n*, negative past the IBS."""
    idx = j.unsqueeze(-1).expand(-1, -1, 3)
    return ((points - torch.gather(ibs_points, 1, idx)) * torch.gather(ibs_normals, 1, idx)).sum(-1)


def ibs_penetration_energy(
    hand_points: Float[Tensor, "B N 3"],
    ibs_points: Float[Tensor, "B M 3"],
    ibs_normals: Float[Tensor, "B M 3"],
    nearest_index: Tensor | None = None,
    near: Tensor | None = None,
) -> Float[Tensor, " B"]:
    """Mean depth [m] of hand points on the object side of the IBS (normals point to the hand side).

    ``nearest_index`` (B, N) long: the nearest IBS point of every hand point, when already known (e.g. from
    a KD-tree); it carries no gradient either way. ``near`` (B, N) bool: only these points count (the others
    have no IBS point within the search radius; the mean still divides by N).
    """
    j = _nearest(hand_points, ibs_points)[1] if nearest_index is None else nearest_index  # (B, N)
    depth = torch.relu(-_height_above(hand_points, ibs_points, ibs_normals, j))
    if near is not None:
        depth = depth * near
    return depth.mean(-1)


def ibs_shortfall_energy(
    hand_points: Float[Tensor, "B N 3"],
    ibs_points: Float[Tensor, "B M 3"],
    ibs_normals: Float[Tensor, "B M 3"],
    margin_m: float,
    nearest_index: Tensor,
    near: Tensor | None = None,
) -> Float[Tensor, " B"]:
    """Summed shortfall [m] of hand points from a clearance ``margin_m`` on the hand side of the IBS:
    relu(margin - (p - p*) . n*), p* the nearest IBS point (``nearest_index`` (B, N) long) and n* its normal (to the
    hand side); only ``near`` (B, N) bool points count, when given. Zero for a hand that keeps ``margin_m`` off the
    IBS everywhere; a point past the IBS pays its depth plus the margin."""
    shortfall = torch.relu(margin_m - _height_above(hand_points, ibs_points, ibs_normals, nearest_index))
    if near is not None:
        shortfall = shortfall * near
    return shortfall.sum(-1)


def table_penetration_energy(
    hand_points: Float[Tensor, "B N 3"],
    plane_normal: Float[Tensor, "B 3"],
    plane_offset_m: Float[Tensor, " B"],
    margin_m: float = 0.0,
) -> Float[Tensor, " B"]:
    """Summed depth [m] of hand points below the table plane raised by ``margin_m``.

    The plane is given in the points' frame: height(p) = n . p + d (n unit, the table's up axis; d [m]), e.g.
    for points in an IBS frame n = R_table_ibs[2, :], d = t_table_ibs[2] (the table top is z = 0 of the table
    frame)."""
    height = (hand_points * plane_normal.unsqueeze(1)).sum(-1) + plane_offset_m.unsqueeze(1)  # (B, N)
    return torch.relu(margin_m - height).sum(-1)


def observed_penetration_energy(
    hand_points: Float[Tensor, "B N 3"],
    scene_points: Float[Tensor, "B S 3"],
    scene_normals: Float[Tensor, "B S 3"],
    shell_m: float,
    nearest_index: Tensor | None = None,
    tangential_m: float = 0.004,
    near: Tensor | None = None,
) -> Float[Tensor, " B"]:
    """Summed depth [m] of hand points behind an observed surface, within a shell ``shell_m`` thick and within
    ``tangential_m`` of the nearest point's normal line.

    depth(p) = -(p - q) . n, q the nearest observed point and n its outward normal (towards the camera). A
    single view sees only the front of each object: a finger wrapped round its back lies deep in the
    surface's shadow, so points deeper than the shell are not counted; within it they are inside the
    object. ``nearest_index`` (B, N) long: the nearest scene point of every hand point, when already known."""
    j = _nearest(hand_points, scene_points)[1] if nearest_index is None else nearest_index  # (B, N)
    q = torch.gather(scene_points, 1, j.unsqueeze(-1).expand(-1, -1, 3))
    n = torch.gather(scene_normals, 1, j.unsqueeze(-1).expand(-1, -1, 3))
    d = hand_points - q
    depth = -(d * n).sum(-1)
    # behind the surface itself, not beside an edge of it: the offset along the surface stays within the cloud's
    # spacing (a finger beside an unseen side face is behind the plane of the seen top face, but not under it)
    tangential2 = (d * d).sum(-1) - depth * depth
    inside = (depth < shell_m) & (tangential2 < tangential_m * tangential_m)
    if near is not None:  # ``near`` (B, N) bool: only these points have a scene point within the search radius
        inside = inside & near
    return torch.where(inside, torch.relu(depth), torch.zeros_like(depth)).sum(-1)


def contact_energy(
    finger_points: Float[Tensor, "B P 3"],
    other_contacts: Float[Tensor, "B C 3"],
    thumb_points: Float[Tensor, "B T 3"],
    thumb_contacts: Float[Tensor, "B D 3"],
    w_other: float = 80.0,
    w_fingers: float = 2.0,
    w_thumb: float = 100.0,
) -> Float[Tensor, " B"]:
    """Weighted mean distances [m] between IBS contacts and the matching hand palmar points."""
    # both directions between fingers and other-finger contacts from one distance matrix (half the cdist work)
    with torch.no_grad():
        D = torch.cdist(finger_points, other_contacts)  # (B, P, C)
        j_fo, j_oc = _argmin(D, -1), _argmin(D, 1)  # (B, P), (B, C)
    d_fo, d_oc = _distance_to(finger_points, other_contacts, j_fo), _distance_to(other_contacts, finger_points, j_oc)
    d_tc, _ = _nearest(thumb_contacts, thumb_points)
    return w_other * d_oc.mean(-1) + w_fingers * d_fo.mean(-1) + w_thumb * d_tc.mean(-1)


def rotation_prior_energy(r6: Float[Tensor, "B 6"]) -> Float[Tensor, " B"]:
    """1 - cos(angle) of the palm rotation given by its 6-D representation r6 (the first two columns of R_ibs_palm,
    normalized as ``rot6d_to_matrix``) from the identity, the IBS frame's own rotation: (1 - (tr R - 1) / 2).
    Smooth at the identity (~ angle^2 / 2), unlike the angle itself."""
    R = rot6d_to_matrix(r6)
    return 1.0 - (R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0
