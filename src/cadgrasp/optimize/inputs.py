"""What stage 2 needs from one sparse IBS: sampled surface points with normals and the two contact sets.

As the official code: 1,024 IBS-surface points with normals, 80 other-finger contacts (the clusters that
passed the force-closure test, when known) and 20 thumb contacts, drawn with replacement. If there is
no other-finger contact, the first 80 surface points stand in; if there is no thumb contact, the first
20 other contacts (or surface points). Normals point to the hand side: away from the nearest scene point
when scene points are given, else flipped to mean +z of the IBS frame (the official rule).
"""

from dataclasses import dataclass

import numpy as np
import torch

from cadgrasp.ibs.encoding import grid_of
from cadgrasp.ibs.frame import table_to_ibs
from cadgrasp.ibs.ranking import orient_towards_hand, pca_normals
from cadgrasp.structures import SparseIBS


@dataclass
class IBSInputs:
    """Per IBS (stacked over a batch of I IBS), in the IBS frame [m]."""

    surface: torch.Tensor  # (I, M, 3)
    normals: torch.Tensor  # (I, M, 3) unit, toward the hand
    other: torch.Tensor  # (I, C, 3)
    thumb: torch.Tensor  # (I, D, 3)
    T_table_ibs: np.ndarray  # (I, 4, 4)


def prepare_inputs(
    ibs_list: list[SparseIBS],
    scene_points_table: list[np.ndarray | None] | None = None,
    kept_other: list[np.ndarray | None] | None = None,
    n_surface: int = 1024,
    n_other: int = 80,
    n_thumb: int = 20,
    seed: int = 0,
    device: str | torch.device = "cpu",
) -> IBSInputs:
    rng = np.random.default_rng(seed)
    S, N, O, T = [], [], [], []
    for i, ibs in enumerate(ibs_list):
        g = grid_of(ibs)
        if not np.all(np.isfinite(ibs.T_table_ibs)):
            raise ValueError(f"IBS {i}: T_table_ibs has NaN or infinite entries")
        if len(ibs.occupancy) < 4:
            raise ValueError(f"IBS {i} has {len(ibs.occupancy)} surface voxels; at least 4 are needed")
        surf = g.centre_of(ibs.occupancy)
        nrm = pca_normals(surf, surf, 2.0 * g.voxel_m + 1e-9)
        scene = None if scene_points_table is None else scene_points_table[i]
        if scene is not None and len(scene):
            nrm = orient_towards_hand(surf, nrm, table_to_ibs(np.asarray(scene, float), ibs.T_table_ibs))
        elif nrm[:, 2].mean() < 0:
            nrm = -nrm
        other_idx = (
            kept_other[i]
            if kept_other is not None and kept_other[i] is not None and len(kept_other[i])
            else (ibs.other)
        )
        other = g.centre_of(other_idx) if len(other_idx) else surf[:n_other]
        thumb = g.centre_of(ibs.thumb) if len(ibs.thumb) else other[:n_thumb]
        pick = rng.integers(len(surf), size=n_surface)
        S.append(surf[pick])
        N.append(nrm[pick])
        O.append(other[rng.integers(len(other), size=n_other)])
        T.append(thumb[rng.integers(len(thumb), size=n_thumb)])
    f = lambda a: torch.as_tensor(np.stack(a), dtype=torch.float32, device=device)  # noqa: E731
    return IBSInputs(f(S), f(N), f(O), f(T), np.stack([i.T_table_ibs for i in ibs_list]))
