"""Energies of the hand alone, shared by grasp synthesis and stage 2. Each returns (B,)."""

import torch
from jaxtyping import Float
from torch import Tensor


def joint_limit_energy(
    q: Float[Tensor, "B J"], lower: Float[Tensor, " J"], upper: Float[Tensor, " J"]
) -> Float[Tensor, " B"]:
    """Sum of limit violations [rad]: zero inside the limits."""
    return (torch.relu(q - upper) + torch.relu(lower - q)).sum(-1)


def self_penetration_energy(
    keypoints: Float[Tensor, "B K 3"], radius: Float[Tensor, " K"], pair_mask: Tensor
) -> Float[Tensor, " B"]:
    """Sum over allowed pairs (``pair_mask`` (K, K) bool, symmetric, counted once) of sphere overlaps [m]."""
    d = torch.cdist(keypoints, keypoints, compute_mode="donot_use_mm_for_euclid_dist")  # (B, K, K)
    overlap = torch.relu(radius[:, None] + radius[None, :] - d)
    return (overlap * torch.triu(pair_mask, 1)).sum((-1, -2))
