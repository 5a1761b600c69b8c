"""The IBS voxel grid: a cube centred on the grasp point, in the IBS frame, indexed by voxel centres.

Voxel (i, j, k) covers [-e/2 + s i, -e/2 + s (i + 1)) on each axis (s = extent / resolution) and its
centre is -e/2 + s (i + 1/2). Every computation uses these centres (the official code mixes lower
corners and centres; cadgrasp does not). Flat index = (i * R + j) * R + k.
"""

from dataclasses import dataclass

import numpy as np
import torch

from cadgrasp.errors import ConfigError
from cadgrasp.structures import IBS_EXTENT_M, IBS_RESOLUTION


@dataclass(frozen=True)
class IBSGrid:
    resolution: int = IBS_RESOLUTION
    """Voxels per axis (R)."""
    extent_m: float = IBS_EXTENT_M
    """Edge length of the cube [m]; 0.2 m / 40 = 5 mm voxels (the paper's ablation: 2.5 / 5 / 10 mm)."""

    def __post_init__(self) -> None:
        if isinstance(self.resolution, bool) or not isinstance(self.resolution, (int, np.integer)):
            raise ConfigError("IBSGrid", "resolution", self.resolution, "must be an integer number of voxels per axis")
        # uint32 flat voxel indices in the IBS files bound R^3
        r_max = int(np.iinfo(np.uint32).max ** (1 / 3))
        if not 2 <= self.resolution <= r_max:
            raise ConfigError("IBSGrid", "resolution", self.resolution, f"must be in [2, {r_max}] (default 40)")
        if not np.isfinite(self.extent_m) or self.extent_m <= 0:
            raise ConfigError("IBSGrid", "extent_m", self.extent_m, "must be a positive length [m] (default 0.2)")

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
