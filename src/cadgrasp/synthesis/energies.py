"""Grasp-synthesis energies on batched tensors (B particles, F fingertip contacts). Each returns (B,).

In the line of DexGraspNet (official reference, appendix A): force closure of the contact points,
contact distance to the object surface and penetration; the self-penetration and joint-limit terms are
shared with stage 2 (``cadgrasp.stage2.energies``). ``mask`` (B, F) bool selects the contacts in use
per particle (the thumb and a random subset of the other fingers), so grasps use different fingers.
"""

import torch
from jaxtyping import Float
from torch import Tensor


def force_closure_energy(
    contacts: Float[Tensor, "B F 3"],
    normals: Float[Tensor, "B F 3"],
    centre: Float[Tensor, " 3"],
    mask: Tensor,
    torque_scale_m: float = 0.05,
) -> Float[Tensor, " B"]:
    """DexGraspNet's ||G n||^2 with unit contact forces along the inward normals: the squared norm of
    the net force plus the squared net torque about ``centre`` divided by ``torque_scale_m`` (a
    characteristic object radius, so both parts are unitless; DexGraspNet takes raw metres, which makes
    the torque part negligible). Zero for an antipodal pair on a sphere."""
    f = -normals * mask.unsqueeze(-1)  # (B, F, 3) pushing into the object
    force = f.sum(1)
    torque = torch.cross(contacts - centre, f, dim=-1).sum(1) / torque_scale_m
    return (force**2).sum(-1) + (torque**2).sum(-1)


def contact_distance_energy(sdf: Float[Tensor, "B F"], mask: Tensor) -> Float[Tensor, " B"]:
    """Sum of |signed distance| [m] of the active contacts to the object surface."""
    return (sdf.abs() * mask).sum(-1)


def pad_alignment_energy(
    pad_normals: Float[Tensor, "B F 3"], object_normals: Float[Tensor, "B F 3"], mask: Tensor
) -> Float[Tensor, " B"]:
    """Sum over active contacts of (1 + n_pad . n_obj) / 2: zero when the fingertip pad faces the
    object (its inward normal opposite the outward surface normal), one when it is perpendicular.
    Not in DexGraspNet (which picks contacts among palmar candidates); it keeps the pads, not the
    nails, on the object, which the evaluator's squeeze needs."""
    return (0.5 * (1 + (pad_normals * object_normals).sum(-1)) * mask).sum(-1)


def penetration_energy(depth: Float[Tensor, "B N"]) -> Float[Tensor, " B"]:
    """Sum of penetration depths [m] of the hand surface points into the scene (objects and table)."""
    return depth.sum(-1)
