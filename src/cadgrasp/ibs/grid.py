"""The IBS voxel grid: a cube centred on the grasp point, in the IBS frame, indexed by voxel centres.

Voxel (i, j, k) covers [-e/2 + s i, -e/2 + s (i + 1)) on each axis (s = extent / resolution) and its
centre is -e/2 + s (i + 1/2). Every computation uses these centres (the official code mixes lower
corners and centres; cadgrasp does not). Flat index = (i * R + j) * R + k.
"""

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class IBSGrid:
    resolution: int = 40
    """Voxels per axis (R)."""
    extent_m: float = 0.2
    """Edge length of the cube [m]; 0.2 m / 40 = 5 mm voxels (the paper's ablation: 2.5 / 5 / 10 mm)."""

    def __post_init__(self) -> None:
        if self.resolution < 2 or self.extent_m <= 0:
            raise ValueError(f"invalid IBS grid {self}")
        if self.resolution**3 > np.iinfo(np.uint32).max:
            raise ValueError("resolution too large")

    @property
    def voxel_m(self) -> float:
        return self.extent_m / self.resolution

    @property
    def num_voxels(self) -> int:
        return self.resolution**3

    def centres(self, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """(R^3, 3) voxel centres [m] in the IBS frame, in flat-index order."""
        c = -self.extent_m / 2 + self.voxel_m * (torch.arange(self.resolution, device=device, dtype=dtype) + 0.5)
        g = torch.stack(torch.meshgrid(c, c, c, indexing="ij"), -1)
        return g.reshape(-1, 3)

    def index_of(self, p: np.ndarray | torch.Tensor) -> tuple:
        """Integer voxel indices (N, 3) of points (N, 3) and a mask of points inside the cube."""
        lib = torch if isinstance(p, torch.Tensor) else np
        half = self.extent_m / 2
        ijk = lib.floor((p + half) / self.voxel_m)
        inside = ((p > -half) & (p < half)).all(-1)
        ijk = ijk.clip(0, self.resolution - 1)
        return (ijk.astype(np.int64) if lib is np else ijk.long()), inside

    def flat(self, ijk: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        R = self.resolution
        return (ijk[..., 0] * R + ijk[..., 1]) * R + ijk[..., 2]

    def unflat(self, flat: np.ndarray) -> np.ndarray:
        R = self.resolution
        flat = np.asarray(flat, dtype=np.int64)
        return np.stack([flat // (R * R), (flat // R) % R, flat % R], -1)

    def centre_of(self, flat: np.ndarray) -> np.ndarray:
        """(N, 3) centres [m] (IBS frame) of flat voxel indices."""
        return -self.extent_m / 2 + self.voxel_m * (self.unflat(flat) + 0.5)
