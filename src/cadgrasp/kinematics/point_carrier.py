"""Carrying link-frame points to the world frame with few torch ops (the optimizers' inner loops)."""

import torch
from torch import Tensor

from cadgrasp.errors import InputError


class PointCarrier:
    """Carries several link-frame point sets to the world frame at once; returns them in the given order.

    The points are stored grouped by link, padded to the largest group: (L, 3, n_max). One batched matmul per
    particle and link moves every group, and one gather picks the real points out. Gathering a 4x4 pose per
    point instead (B, N, 4, 4) and multiplying N tiny matrices cost 2.7x more forward and backward (LEAP, 1,962
    points on 17 links, 5 particles: 3.7 ms against 1.4 ms per step, 1 thread); the products are the same."""

    def __init__(self, sets: list[tuple[Tensor, Tensor]]) -> None:
        points = torch.cat([p for p, _ in sets])  # (N, 3)
        link = torch.cat([lk for _, lk in sets])
        self.sizes = [len(p) for p, _ in sets]
        self.num_links = int(link.max()) + 1 if len(link) else 1
        counts = torch.bincount(link, minlength=self.num_links)
        self.n_max = max(int(counts.max()), 1) if len(link) else 1
        order = torch.argsort(link, stable=True)
        start = torch.cumsum(counts, 0) - counts
        slot = torch.empty_like(link)
        slot[order] = link[order] * self.n_max + torch.arange(len(link), device=link.device) - start[link[order]]
        self.slot = slot  # (N,) position of each point in the padded (L n_max) layout
        padded = torch.zeros(self.num_links * self.n_max, 3, device=points.device, dtype=points.dtype)
        padded[slot] = points
        self.grouped = padded.view(self.num_links, self.n_max, 3).transpose(1, 2).contiguous()  # (L, 3, n_max)

    def __call__(self, link_poses: Tensor) -> list[Tensor]:
        B, L = link_poses.shape[:2]
        if L < self.num_links:
            raise InputError(f"PointCarrier has points on link {self.num_links - 1} but got poses of {L} links")
        T = link_poses[:, : self.num_links]
        world = T[..., :3, :3] @ self.grouped + T[..., :3, 3:]  # (B, L, 3, n_max)
        pts = world.transpose(2, 3).reshape(B, self.num_links * self.n_max, 3).index_select(1, self.slot)
        return list(torch.split(pts, self.sizes, 1))


__all__ = ["PointCarrier"]
