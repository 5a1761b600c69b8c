"""Continuous 6-D rotation representation (the first two columns of R), symmetric ("robust") variant."""

import torch
from jaxtyping import Float
from torch import Tensor


def matrix_to_rot6d(R: Float[Tensor, "B 3 3"]) -> Float[Tensor, "B 6"]:
    """(R00, R10, R20, R01, R11, R21): the first two columns."""
    return torch.cat([R[:, :, 0], R[:, :, 1]], -1)


def rot6d_to_matrix(r: Float[Tensor, "B 6"]) -> Float[Tensor, "B 3 3"]:
    """Symmetric orthogonalization: x, y normalized; m = unit(x + y), o = unit(x - y);
    x' = unit(m + o), y' = unit(m - o), z = x' x y'. Both input columns are treated alike."""
    x = torch.nn.functional.normalize(r[:, :3], dim=-1)
    y = torch.nn.functional.normalize(r[:, 3:], dim=-1)
    m = torch.nn.functional.normalize(x + y, dim=-1)
    o = torch.nn.functional.normalize(x - y, dim=-1)
    x2 = torch.nn.functional.normalize(m + o, dim=-1)
    y2 = torch.nn.functional.normalize(m - o, dim=-1)
    z = torch.nn.functional.normalize(torch.cross(x2, y2, dim=-1), dim=-1)
    return torch.stack([x2, y2, z], -1)
