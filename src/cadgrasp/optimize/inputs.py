"""What stage 2 needs from one IBS candidate: sampled surface points with normals and the two contact sets.

As the official code: 1,024 IBS-surface points with normals, 80 other-finger contacts (the clusters that
passed the force-closure test, when the candidate was ranked) and 20 thumb contacts, drawn with
replacement. If there is no other-finger contact, the first 80 surface points stand in; if there is no
thumb contact, the first 20 other contacts (or surface points). Normals point to the hand side: away from
the nearest point of the candidate's own cloud (for a camera, the single view's partial cloud; the
complete scene only when the candidate says so), or, for an empty cloud, flipped to mean +z of the IBS
frame (the official rule). These normals are what the penetration term measures hand points against.
"""

from dataclasses import dataclass

import numpy as np
import torch

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.ibs.encoding import grid_of
from cadgrasp.ibs.frame import table_to_ibs
from cadgrasp.ibs.ranking import orient_towards_hand, pca_normals
from cadgrasp.structures import IBSCandidate


@dataclass(frozen=True)
class InputConfig:
    """How many points of each set stage 2 samples per IBS (official: 1,024 / 80 / 20)."""

    n_surface: int = 1024
    """IBS-surface points (with normals) for the penetration term."""
    n_other: int = 80
    """Other-finger contact points."""
    n_thumb: int = 20
    """Thumb contact points."""
    seed: int = 0
    """Seed of the draws (one stream for the whole batch, in candidate order)."""

    def __post_init__(self) -> None:
        for name in ("n_surface", "n_other", "n_thumb"):
            if getattr(self, name) < 1:
                raise ConfigError("InputConfig", name, getattr(self, name), "must be >= 1")


@dataclass
class IBSInputs:
    """Per IBS (stacked over a batch of I IBS), in the IBS frame [m]."""

    surface: torch.Tensor  # (I, M, 3)
    normals: torch.Tensor  # (I, M, 3) unit, toward the hand
    other: torch.Tensor  # (I, C, 3)
    thumb: torch.Tensor  # (I, D, 3)
    T_table_ibs: np.ndarray  # (I, 4, 4)


def prepare_inputs(
    candidates: list[IBSCandidate], config: InputConfig | None = None, device: str | torch.device = "cpu"
) -> IBSInputs:
    """Stage-2 inputs of I candidates, in their order (see the module docstring)."""
    cfg = config or InputConfig()
    if not candidates:
        raise InputError("prepare_inputs got no IBS candidate; pass at least one")
    rng = np.random.default_rng(cfg.seed)
    S, N, O, T = [], [], [], []
    for i, cand in enumerate(candidates):
        ibs = cand.ibs
        g = grid_of(ibs)
        if not np.all(np.isfinite(ibs.T_table_ibs)):
            raise InputError(f"IBS {i}: T_table_ibs has NaN or infinite entries; check the stage-1 wrist pose")
        if len(ibs.occupancy) < 4:
            raise InputError(
                f"IBS {i} has {len(ibs.occupancy)} surface voxels; at least 4 are needed (drop the candidate)"
            )
        surf = g.centre_of(ibs.occupancy)
        nrm = pca_normals(surf, surf, 2.0 * g.voxel_m + 1e-9)
        if len(cand.cloud):
            nrm = orient_towards_hand(surf, nrm, table_to_ibs(cand.cloud, ibs.T_table_ibs))
        elif nrm[:, 2].mean() < 0:
            nrm = -nrm
        kept = cand.kept_other
        other_idx = kept if kept is not None and len(kept) else ibs.other
        thumb_idx = cand.kept_thumb if cand.kept_thumb is not None else ibs.thumb
        other = g.centre_of(other_idx) if len(other_idx) else surf[: cfg.n_other]
        thumb = g.centre_of(thumb_idx) if len(thumb_idx) else other[: cfg.n_thumb]
        pick = rng.integers(len(surf), size=cfg.n_surface)
        S.append(surf[pick])
        N.append(nrm[pick])
        O.append(other[rng.integers(len(other), size=cfg.n_other)])
        T.append(thumb[rng.integers(len(thumb), size=cfg.n_thumb)])
    f = lambda a: torch.as_tensor(np.stack(a), dtype=torch.float32, device=device)  # noqa: E731
    return IBSInputs(f(S), f(N), f(O), f(T), np.stack([c.ibs.T_table_ibs for c in candidates]))
