"""What stage 2 needs from one IBS candidate: sampled surface points with normals and the two contact sets.

As the official code: 1,024 IBS-surface points with normals, 80 other-finger contacts (the clusters that
passed the force-closure test, when the candidate was ranked) and 20 thumb contacts, drawn with
replacement. If there is no other-finger contact, the first 80 surface points stand in; if there is no
thumb contact, the first 20 other contacts (or surface points). Normals point to the hand side: away from
the nearest point of the candidate's own cloud (for a camera, the single view's partial cloud; the
complete scene only when the candidate says so), or, for an empty cloud, flipped to mean +z of the IBS
frame (the official rule). These normals are what the penetration term measures hand points against.

Not official: for a candidate with a ``viewpoint`` (an observed single-view cloud and its camera centre), up to
``n_scene`` points of that cloud within ``scene_radius_m`` of the IBS origin and above the table top, with PCA
normals turned towards the camera (a visible surface faces the camera), for stage 2's observed-surface term.
"""

from dataclasses import dataclass

import numpy as np
import torch

from cadgrasp.configs import check_fields
from cadgrasp.errors import InputError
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
    n_scene: int = 1024
    """Observed-cloud points (with normals) for the observed-surface term, per IBS with a viewpoint."""
    scene_radius_m: float = 0.15
    """Observed points farther than this from the IBS origin are left out (the hand spans ~0.2 m)."""
    scene_min_height_m: float = 0.005
    """Observed points lower than this above the table top are left out (the table term covers the table)."""
    scene_normal_radius_m: float = 0.01
    """Neighbourhood radius of the observed points' PCA normals."""
    seed: int = 0
    """Seed of the draws (one stream for the whole batch, in candidate order)."""

    def __post_init__(self) -> None:
        check_fields(self, "> 0", "scene_radius_m", "scene_normal_radius_m", unit="[m]")
        check_fields(self, "finite", "scene_min_height_m", unit="[m]")
        check_fields(self, "int >= 1", "n_surface", "n_other", "n_thumb", "n_scene")


@dataclass
class IBSInputs:
    """Per IBS (stacked over a batch of I IBS), in the IBS frame [m]."""

    surface: torch.Tensor  # (I, M, 3)
    normals: torch.Tensor  # (I, M, 3) unit, toward the hand
    other: torch.Tensor  # (I, C, 3)
    thumb: torch.Tensor  # (I, D, 3)
    T_table_ibs: np.ndarray  # (I, 4, 4)
    scene: torch.Tensor | None = None
    """(I, S, 3) observed-cloud points near each IBS (zeros where ``has_scene`` is False); None: no
    observed-surface term."""
    scene_normals: torch.Tensor | None = None
    """(I, S, 3) unit, outward (towards the camera)."""
    has_scene: torch.Tensor | None = None
    """(I,) bool: the IBS has observed points for the observed-surface term."""


def prepare_inputs(
    candidates: list[IBSCandidate],
    config: InputConfig | None = None,
    device: str | torch.device = "cpu",
    observed: bool = True,
) -> IBSInputs:
    """Stage-2 inputs of I candidates, in their order (see the module docstring). ``observed`` False: no
    observed-cloud points (their normals cost a KD-tree per IBS, wasted when the optimizer's term is off)."""
    cfg = config or InputConfig()
    if not candidates:
        raise InputError("prepare_inputs got no IBS candidate; pass at least one")
    rng = np.random.default_rng(cfg.seed)
    scene_rng = np.random.default_rng([cfg.seed, 1])  # its own stream: the official draws stay as they were
    S, N, O, T, P, PN, has = [], [], [], [], [], [], []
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
        kept = cand.kept_other
        other_idx = kept if kept is not None and len(kept) else ibs.other
        thumb_idx = cand.kept_thumb if cand.kept_thumb is not None else ibs.thumb
        other = g.centre_of(other_idx) if len(other_idx) else surf[: cfg.n_other]
        thumb = g.centre_of(thumb_idx) if len(thumb_idx) else other[: cfg.n_thumb]
        pick = rng.integers(len(surf), size=cfg.n_surface)
        radius = 2.0 * g.voxel_m + 1e-9
        if len(cand.cloud):
            # normals only where drawn: a point's normal and its orientation depend on that point alone, and the
            # 1,024 draws with replacement hit about a third of a typical IBS's ~3,000 voxels (the same normals)
            drawn, back = np.unique(pick, return_inverse=True)
            nrm = pca_normals(surf[drawn], surf, radius)
            nrm = orient_towards_hand(surf[drawn], nrm, cand.cloud, ibs.T_table_ibs)[back]
        else:  # the official rule flips them all by the mean z of every voxel's normal
            nrm = pca_normals(surf, surf, radius)
            nrm = (-nrm if nrm[:, 2].mean() < 0 else nrm)[pick]
        S.append(surf[pick])
        N.append(nrm)
        O.append(other[rng.integers(len(other), size=cfg.n_other)])
        T.append(thumb[rng.integers(len(thumb), size=cfg.n_thumb)])
        pts, nrm = _scene_points(cand, cfg, scene_rng) if observed else (None, None)
        has.append(pts is not None)
        P.append(pts if pts is not None else np.zeros((cfg.n_scene, 3)))
        PN.append(nrm if nrm is not None else np.zeros((cfg.n_scene, 3)))
    f = lambda a: torch.as_tensor(np.stack(a), dtype=torch.float32, device=device)  # noqa: E731
    T_table_ibs = np.stack([c.ibs.T_table_ibs for c in candidates])
    if not any(has):
        return IBSInputs(f(S), f(N), f(O), f(T), T_table_ibs)
    return IBSInputs(f(S), f(N), f(O), f(T), T_table_ibs, f(P), f(PN), torch.tensor(has, device=device))


MIN_SCENE_POINTS = 16
"""An IBS with fewer observed points near it gets no observed-surface term (too few to say where a surface is)."""


def _scene_points(
    cand: IBSCandidate, cfg: InputConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
    """(n_scene, 3) observed points near the IBS and their outward normals, IBS frame; (None, None) without a
    viewpoint or with fewer than ``MIN_SCENE_POINTS`` of them."""
    if cand.viewpoint is None or not len(cand.cloud):
        return None, None
    cloud, T = cand.cloud, cand.ibs.T_table_ibs
    near = (np.linalg.norm(cloud - T[:3, 3], axis=1) < cfg.scene_radius_m) & (cloud[:, 2] > cfg.scene_min_height_m)
    idx = np.flatnonzero(near)
    if len(idx) < MIN_SCENE_POINTS:
        return None, None
    pick = idx[rng.choice(len(idx), size=cfg.n_scene, replace=len(idx) < cfg.n_scene)]
    q = cloud[pick]
    nrm = pca_normals(q, cloud[idx], cfg.scene_normal_radius_m, k=32)
    nrm = np.where((((cand.viewpoint - q) * nrm).sum(1) < 0)[:, None], -nrm, nrm)  # towards the camera
    return table_to_ibs(q, T), nrm @ T[:3, :3]  # rows: R_ibs_table n = (n^T R_table_ibs)^T
