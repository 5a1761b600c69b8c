"""Nearest-neighbour distances between point sets.

Two interchangeable paths: a KD-tree (SciPy's ``cKDTree``; the fast CPU path) and brute force in torch,
chunked so memory stays bounded (the CUDA path, and the reference the KD-tree is tested against).
``backend="auto"`` picks the KD-tree for CPU tensors and torch for CUDA tensors.
"""

import numpy as np
import torch
from jaxtyping import Float
from torch import Tensor

from cadgrasp.errors import ConfigError, InputError

BACKENDS = ("auto", "kdtree", "torch")


class PointSet:
    """A point set prepared for nearest-neighbour queries (the KD-tree is built once)."""

    def __init__(self, points: Float[Tensor, "P 3"], backend: str = "auto", chunk: int = 4096) -> None:
        if backend not in BACKENDS:
            raise ConfigError("PointSet", "backend", backend, f"use one of {BACKENDS}")
        if points.shape[0] == 0:
            raise InputError("nearest neighbours: the point set is empty; pass at least one point")
        self.points = points
        self.chunk = chunk
        self.backend = ("torch" if points.is_cuda else "kdtree") if backend == "auto" else backend
        self._tree = None
        if self.backend == "kdtree":
            from scipy.spatial import cKDTree

            self._tree = cKDTree(points.detach().cpu().double().numpy())

    def query(self, q: Float[Tensor, "Q 3"]) -> tuple[Float[Tensor, " Q"], Tensor]:
        """Distance [m] to the nearest point and its index (Q,) long, on q's device and dtype."""
        if self._tree is not None:
            d, i = self._tree.query(q.detach().cpu().double().numpy(), k=1, workers=-1)
            return (
                torch.as_tensor(d, dtype=q.dtype, device=q.device),
                torch.as_tensor(np.asarray(i), dtype=torch.long, device=q.device),
            )
        return nearest_bruteforce(q, self.points, self.chunk)


def nearest_bruteforce(
    query: Float[Tensor, "Q 3"], points: Float[Tensor, "P 3"], chunk: int = 4096
) -> tuple[Float[Tensor, " Q"], Tensor]:
    """Brute-force nearest neighbours in torch; memory O(chunk x P), the result does not depend on chunk."""
    d_out = torch.empty(query.shape[0], device=query.device, dtype=query.dtype)
    i_out = torch.empty(query.shape[0], device=query.device, dtype=torch.long)
    for s in range(0, query.shape[0], chunk):
        # exact differences, not the |x|^2 + |y|^2 - 2xy shortcut that loses mm-level precision in float32
        d = torch.cdist(query[s : s + chunk], points, compute_mode="donot_use_mm_for_euclid_dist")  # (c, P)
        v, i = d.min(1)
        d_out[s : s + chunk] = v
        i_out[s : s + chunk] = i
    return d_out, i_out


def nearest(query: Tensor, points: Tensor, chunk: int = 4096, backend: str = "auto") -> tuple[Tensor, Tensor]:
    return PointSet(points, backend, chunk).query(query)
