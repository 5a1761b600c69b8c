"""IBS encodings: the network target, the observation condition grid, and decoding back to points.

Network target (2, R, R, R) float32, as the official training loader (the paper's "3 channels of
+-1" is not what the code does):
  ch0 = +1 occupied, -1 otherwise; ch1 = -1 by default, +1 other-finger contact, +2 thumb contact.
Decoding (of a target or a network sample): occupancy = ch0 > 0, other = 0.5 < ch1 < 1.5,
thumb = ch1 > 1.5 (the release's IBSFilter decodes differently and rejects everything; not copied).
Condition (1, R, R, R) float32 {0, 1}: voxels containing at least one observed point (table frame ->
IBS frame), points strictly inside the cube.
"""

from typing import Any

import numpy as np

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.ibs.frame import ibs_to_table, table_to_ibs
from cadgrasp.ibs.grid import IBSGrid
from cadgrasp.structures import SparseIBS


def grid_of(ibs: SparseIBS) -> IBSGrid:
    return IBSGrid(ibs.resolution, ibs.extent_m)


def to_network_target(ibs: SparseIBS) -> np.ndarray:
    g = grid_of(ibs)
    x = -np.ones((2, g.num_voxels), dtype=np.float32)
    x[0, ibs.occupancy] = 1.0
    x[1, ibs.other] = 1.0
    x[1, ibs.thumb] = 2.0  # thumb overwrites
    R = g.resolution
    return x.reshape(2, R, R, R)


def decode_channels(x: Any) -> tuple[Any, Any, Any]:
    """(occupancy, other-finger, thumb) boolean grids (..., R, R, R) of network-encoded grids (..., 2, R, R, R), a
    NumPy array or a torch tensor alike: ch0 > 0; 0.5 < ch1 < 1.5; ch1 > 1.5 (the one decoding of targets and
    samples; module docstring)."""
    c0, c1 = x[..., 0, :, :, :], x[..., 1, :, :, :]
    return c0 > 0, (c1 > 0.5) & (c1 < 1.5), c1 > 1.5


def from_network_output(x: np.ndarray, T_table_ibs: np.ndarray, grid: IBSGrid | None = None, **meta) -> SparseIBS:
    """Decode a (2, R, R, R) target or network sample into a ``SparseIBS`` (:func:`decode_channels`)."""
    x = np.asarray(x)
    R = x.shape[-1]
    if x.shape != (2, R, R, R):
        raise InputError(f"expected a (2, R, R, R) IBS tensor, got shape {tuple(x.shape)}")
    g = grid or IBSGrid(R)
    occupancy, other, thumb = (np.flatnonzero(v.reshape(-1)) for v in decode_channels(x))
    return SparseIBS(
        occupancy=occupancy,
        other=other,
        thumb=thumb,
        T_table_ibs=np.asarray(T_table_ibs),
        resolution=g.resolution,
        extent_m=g.extent_m,
        **meta,
    )


def condition_grid(points_table: np.ndarray, T_table_ibs: np.ndarray, grid: IBSGrid) -> np.ndarray:
    """(1, R, R, R) occupancy of the observed cloud in the IBS frame."""
    p = table_to_ibs(np.asarray(points_table, dtype=np.float64), T_table_ibs)
    ijk, inside = grid.index_of(p)
    out = np.zeros(grid.num_voxels, dtype=np.float32)
    out[grid.flat(ijk[inside])] = 1.0
    R = grid.resolution
    return out.reshape(1, R, R, R)


def ibs_point_sets(ibs: SparseIBS, frame: str = "ibs") -> dict[str, np.ndarray]:
    """Voxel-centre coordinates [m] of the surface, other-finger and thumb voxels (``ibs`` or ``table`` frame)."""
    g = grid_of(ibs)
    out = {"surface": g.centre_of(ibs.occupancy), "other": g.centre_of(ibs.other), "thumb": g.centre_of(ibs.thumb)}
    if frame == "table":
        out = {k: ibs_to_table(v, ibs.T_table_ibs) for k, v in out.items()}
    elif frame != "ibs":
        raise ConfigError("ibs_points", "frame", frame, "use 'ibs' or 'table'")
    return out


def visible(ibs: SparseIBS, points_table: np.ndarray, radius_m: float = 0.01) -> bool:
    """True when the grasp point (IBS origin) is within ``radius_m`` of the observed cloud."""
    p = ibs.T_table_ibs[:3, 3]
    return bool(np.min(np.linalg.norm(np.asarray(points_table) - p, axis=1)) < radius_m)
