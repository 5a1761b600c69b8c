"""Random rotations, Euler angles and farthest-point sampling, shared by every stage."""

import numpy as np
import torch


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
    """Indices (k,) of k farthest-point samples (start chosen by seed)."""
    n = points.shape[0]
    if k >= n:
        return torch.arange(n, device=points.device)
    g = torch.Generator().manual_seed(seed)
    idx = torch.empty(k, dtype=torch.long, device=points.device)
    idx[0] = int(torch.randint(n, (1,), generator=g))
    pts = points.detach().cpu().numpy().astype(np.float32)
    dist = np.full(n, np.inf, dtype=np.float32)
    out = np.empty(k, dtype=np.int64)
    out[0] = int(idx[0])
    for i in range(1, k):
        diff = pts - pts[out[i - 1]]
        np.minimum(dist, np.einsum("ij,ij->i", diff, diff), out=dist)
        out[i] = int(np.argmax(dist))
    return torch.as_tensor(out, device=points.device)
