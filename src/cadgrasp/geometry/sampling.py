"""Random rotations, Euler angles and farthest-point sampling, shared by every stage."""

import numpy as np
import torch


def evenly_spaced_indices(n: int, k: int | None) -> np.ndarray:
    """Indices of at most ``k`` items spread evenly over ``range(n)`` (all of them when ``k`` is None or >= n)."""
    if k is None or k >= n:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, k).round().astype(np.int64))


def random_quat(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random unit quaternion (w, x, y, z), w >= 0."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def euler_zyx_to_matrix_torch(a: torch.Tensor) -> torch.Tensor:
    """Rz(a2) Ry(a1) Rx(a0) for angles (B, 3) [rad]."""
    cx, cy, cz = torch.cos(a).unbind(-1)
    sx, sy, sz = torch.sin(a).unbind(-1)
    Rx = torch.stack([torch.ones_like(cx), 0 * cx, 0 * cx, 0 * cx, cx, -sx, 0 * cx, sx, cx], -1).reshape(-1, 3, 3)
    Ry = torch.stack([cy, 0 * cy, sy, 0 * cy, torch.ones_like(cy), 0 * cy, -sy, 0 * cy, cy], -1).reshape(-1, 3, 3)
    Rz = torch.stack([cz, -sz, 0 * cz, sz, cz, 0 * cz, 0 * cz, 0 * cz, torch.ones_like(cz)], -1).reshape(-1, 3, 3)
    return Rz @ Ry @ Rx


def farthest_point_sampling(points: torch.Tensor, k: int, seed: int = 0) -> torch.Tensor:
    """Indices (k,) of k farthest-point samples of points (N, 3), the start drawn by ``seed``; all N when k >= N."""
    n = points.shape[0]
    if k >= n:
        return torch.arange(n, device=points.device)
    g = torch.Generator().manual_seed(seed)
    start = int(torch.randint(n, (1,), generator=g))
    out = farthest_point_indices(points.detach().cpu().numpy(), k, start)
    return torch.as_tensor(out, device=points.device)


def farthest_point_indices(points: np.ndarray, k: int, start: int) -> np.ndarray:
    """Indices (k,) of ``k`` farthest-point samples of ``points`` (M, 3), M >= k, from index ``start``.

    The one FPS of the package: per-axis float32 arrays (1,024 of 20,000 points: ~0.09 s on 2 cores, ~10x faster
    than one (M, 3) array's einsum; the same samples on the hands' surface points, tested)."""
    x, y, z = (np.ascontiguousarray(points[:, i], dtype=np.float32) for i in range(3))
    dist = np.full(len(x), np.inf, dtype=np.float32)
    out = np.empty(k, dtype=np.int64)
    i = int(start)
    for j in range(k):
        out[j] = i
        d = (x - x[i]) ** 2
        d += (y - y[i]) ** 2
        d += (z - z[i]) ** 2
        np.minimum(dist, d, out=dist)
        i = int(dist.argmax())
    return out
