"""Sparse IBS labels from a hand at a grasp pose and the scene's complete geometry.

Follows the official construction (official section 2), on voxel centres:

1. Candidates: grid points with |d_S - d_H| < 2 delta (delta = voxel size; d_S, d_H: distance to
   the nearest scene / hand point).
2. Refinement towards the bisector, at most 20 steps, until max |d_S - d_H| < 1e-5 m: with u_S, u_H the
   unit vectors to the nearest scene / hand point and D = d_S - d_H,
   s = clip(D / (1 - u_S . u_H), -1 cm, 1 cm); x += s u_S if D > 0, else x -= s u_H.
3. Occupancy: voxels containing a refined point (points that leave the cube are dropped; the official
   code clamps them onto the border voxels).
4. Contact: occupied voxels whose centre is within 1.5 delta of the target object and of the hand;
   thumb: contact voxels within 1.7 delta of the thumb links; other = contact and not thumb (palm
   contacts count as other, as in the official labels).
5. Table cut: voxels whose centre is below the table (z < 0, table frame) are cleared, contacts too
   (the official code clears only occupancy; cadgrasp keeps contacts a subset of the surface).
"""

from dataclasses import dataclass, field

import numpy as np
import torch

from cadgrasp.ibs.distances import PointSet
from cadgrasp.ibs.frame import ibs_frame, table_to_ibs
from cadgrasp.ibs.grasp_point import grasp_point_from_surface, palm_axis
from cadgrasp.ibs.grid import IBSGrid
from cadgrasp.ibs.scene_points import ScenePointConfig, ScenePoints
from cadgrasp.kinematics.hand_model import HandModel, transform_link_points
from cadgrasp.kinematics.point_sets import PointSetConfig, sample_hand_point_sets
from cadgrasp.structures import GraspSet, Scene, SparseIBS


@dataclass(frozen=True)
class IBSLabelConfig:
    grid: IBSGrid = field(default_factory=IBSGrid)
    refine: bool = True
    """False: the official variant without refinement, |d_S - d_H| < delta at the voxel centres."""
    candidate_factor: float = 2.0
    refine_iters: int = 20
    refine_tol_m: float = 1e-5
    step_clip_m: float = 0.01
    contact_factor: float = 1.5
    thumb_factor: float = 1.7
    hand_points: PointSetConfig = field(default_factory=lambda: PointSetConfig(points_per_link=300))
    """300 per link, as the official 300 per link on the collision boxes."""
    scene_points: ScenePointConfig = field(default_factory=ScenePointConfig)
    chunk: int = 4096
    """Query points per brute-force distance chunk (memory ~ chunk x points x 4 bytes)."""
    nn_backend: str = "auto"
    """Nearest neighbours: ``kdtree`` (CPU), ``torch`` (chunked brute force, CPU or CUDA), ``auto``."""


def ibs_from_point_sets(
    grid_points: torch.Tensor,
    grid_z_table: torch.Tensor,
    S: torch.Tensor,
    O: torch.Tensor,
    H: torch.Tensor,
    T: torch.Tensor,
    cfg: IBSLabelConfig,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Boolean (R^3,) occupancy, other-contact and thumb-contact masks; all points in the IBS frame.

    grid_points (R^3, 3) voxel centres; grid_z_table (R^3,) their table-frame heights; S scene, O target
    object, H hand and T thumb point sets (N_*, 3).
    """
    g = cfg.grid
    delta = g.voxel_m
    nn = lambda pts: PointSet(pts, cfg.nn_backend, cfg.chunk)  # noqa: E731
    S_nn, H_nn = nn(S), nn(H)
    band = (cfg.candidate_factor if cfg.refine else 1.0) * delta
    todo = _near_bisector(grid_points, S_nn, H_nn, g, band)
    dS = torch.full((g.num_voxels,), float("inf"), device=grid_points.device, dtype=grid_points.dtype)
    dH = dS.clone()
    dS[todo], _ = S_nn.query(grid_points[todo])
    dH[todo], _ = H_nn.query(grid_points[todo])
    occ = torch.zeros(g.num_voxels, dtype=torch.bool, device=grid_points.device)
    if cfg.refine:
        cand = torch.nonzero((dS - dH).abs() < cfg.candidate_factor * delta).squeeze(1)
        x = grid_points[cand].clone()
        active = torch.arange(x.shape[0], device=x.device)
        for _ in range(cfg.refine_iters):
            # a point whose |D| is below the tolerance has converged and stays put (the official loop
            # stops when all have; freezing each one as it converges gives the same points, faster)
            if active.numel() == 0:
                break
            xa = x[active]
            ds, js = S_nn.query(xa)
            dh, jh = H_nn.query(xa)
            D = ds - dh
            moving = D.abs() >= cfg.refine_tol_m
            active, xa, ds, dh, D, js, jh = (
                active[moving],
                xa[moving],
                ds[moving],
                dh[moving],
                D[moving],
                js[moving],
                jh[moving],
            )
            uS = (S[js] - xa) / ds.clamp_min(1e-12).unsqueeze(1)
            uH = (H[jh] - xa) / dh.clamp_min(1e-12).unsqueeze(1)
            step = (D / (1 - (uS * uH).sum(1) + 1e-6)).clamp(-cfg.step_clip_m, cfg.step_clip_m)
            x[active] = torch.where((D > 0).unsqueeze(1), xa + step.unsqueeze(1) * uS, xa - step.unsqueeze(1) * uH)
        ijk, inside = g.index_of(x)
        occ[g.flat(ijk[inside])] = True
    else:
        occ = (dS - dH).abs() < delta
    occ &= grid_z_table >= 0
    idx = torch.nonzero(occ).squeeze(1)
    missing = idx[torch.isinf(dH[idx])]  # refined points can land in voxels that were not queried
    if missing.numel():
        dH[missing], _ = H_nn.query(grid_points[missing])
    contact = torch.zeros_like(occ)
    thumb = torch.zeros_like(occ)
    if idx.numel() and O.shape[0]:
        dO, _ = nn(O).query(grid_points[idx])
        is_contact = (dO < cfg.contact_factor * delta) & (dH[idx] < cfg.contact_factor * delta)
        contact[idx[is_contact]] = True
        if T.shape[0] and is_contact.any():
            ci = idx[is_contact]
            dT, _ = nn(T).query(grid_points[ci])
            thumb[ci[dT < cfg.thumb_factor * delta]] = True
    return occ, contact & ~thumb, thumb


def _near_bisector(grid_points: torch.Tensor, S_nn: PointSet, H_nn: PointSet, g: IBSGrid, band: float) -> torch.Tensor:
    """Flat indices of the voxels whose |d_S - d_H| may be below ``band``, found without querying them all.

    Distances are 1-Lipschitz, so over a 2x2x2 block of voxel centres (each within r = sqrt(3) delta / 2
    of the block centre) |d_S - d_H| changes by at most 2 r: blocks whose centre has
    |d_S - d_H| >= band + 2 r hold no candidate. Exact, about 4x fewer queries.
    """
    R = g.resolution
    if R % 2:
        return torch.arange(g.num_voxels, device=grid_points.device)
    blocks = grid_points.reshape(R // 2, 2, R // 2, 2, R // 2, 2, 3).mean(dim=(1, 3, 5)).reshape(-1, 3)
    dS, _ = S_nn.query(blocks)
    dH, _ = H_nn.query(blocks)
    keep = ((dS - dH).abs() < band + np.sqrt(3) * g.voxel_m).reshape(R // 2, 1, R // 2, 1, R // 2, 1)
    keep = keep.expand(R // 2, 2, R // 2, 2, R // 2, 2).reshape(-1)
    return torch.nonzero(keep).squeeze(1)


class IBSLabeler:
    """Computes IBS labels for the grasps of one hand in one scene (scene samples computed once)."""

    def __init__(
        self, scene: Scene, hand: str, config: IBSLabelConfig | None = None, device: str | torch.device = "cpu"
    ) -> None:
        self.cfg = config or IBSLabelConfig()
        self.device = torch.device(device)
        self.scene = scene
        self.hand = HandModel(hand, device=self.device, dtype=torch.float32)
        self.points = sample_hand_point_sets(self.hand, self.cfg.hand_points)
        thumb_links = [self.hand.link_index(n) for n in self.hand.spec.thumb_links]
        self.thumb_mask = torch.isin(self.points.surface_link, torch.tensor(thumb_links, device=self.device))
        self.scene_points = ScenePoints(scene, self.cfg.scene_points)
        self.grid_points = self.cfg.grid.centres(self.device)
        self._grid_np = self.grid_points.double().cpu().numpy()

    def grasp_points(self, grasps: GraspSet) -> tuple[np.ndarray, list[int]]:
        """Grasp points (N, 3) (the stored ones, else computed) and target object indices."""
        names = self.scene.object_names()
        targets = []
        for i in range(len(grasps)):
            t = grasps.target[i] if grasps.target is not None else None
            targets.append(names.index(t) if t in names else -1)
        if grasps.point is not None:
            pts = np.asarray(grasps.point, dtype=np.float64)
        else:
            c, a = palm_axis(self.hand, grasps.T_table_wrist, grasps.q)
            pts = np.zeros((len(grasps), 3))
            for i in range(len(grasps)):
                k = targets[i] if targets[i] >= 0 else self.scene_points.nearest_object(c[i])
                surf = self.scene_points.per_object[k]
                pts[i] = grasp_point_from_surface(c[i], a[i], surf[: min(len(surf), 1000)])
        targets = [t if t >= 0 else self.scene_points.nearest_object(p) for t, p in zip(targets, pts)]
        return pts, targets

    def label(self, grasps: GraspSet) -> list[SparseIBS]:
        if not self.scene.objects:
            raise ValueError(f"scene {self.scene.name!r} has no objects to grasp")
        pts, targets = self.grasp_points(grasps)
        T_ibs = ibs_frame(grasps.T_table_wrist, pts, self.hand.spec)
        with torch.no_grad():
            poses = self.hand.forward_kinematics(
                torch.as_tensor(grasps.q, dtype=torch.float32, device=self.device),
                torch.as_tensor(grasps.T_table_wrist, dtype=torch.float32, device=self.device),
            )
            hand_table = transform_link_points(poses, self.points.surface_points, self.points.surface_link)
        g = self.cfg.grid
        out = []
        for i in range(len(grasps)):
            T = T_ibs[i]

            def to(p: np.ndarray, T: np.ndarray = T) -> torch.Tensor:
                return torch.as_tensor(table_to_ibs(p, T), dtype=torch.float32, device=self.device)

            S = to(self.scene_points.scene_set(pts[i][:2]))
            O = to(self.scene_points.per_object[targets[i]])
            H = to(hand_table[i].cpu().double().numpy())
            z_table = (self._grid_np @ T[:3, :3].T + T[:3, 3])[:, 2]
            occ, other, thumb = ibs_from_point_sets(
                self.grid_points,
                torch.as_tensor(z_table, device=self.device),
                S,
                O,
                H,
                H[self.thumb_mask],
                self.cfg,
            )
            out.append(
                SparseIBS(
                    occupancy=torch.nonzero(occ).squeeze(1).cpu().numpy(),
                    other=torch.nonzero(other).squeeze(1).cpu().numpy(),
                    thumb=torch.nonzero(thumb).squeeze(1).cpu().numpy(),
                    T_table_ibs=T,
                    resolution=g.resolution,
                    extent_m=g.extent_m,
                    grasp_index=i,
                    target=self.scene.objects[targets[i]].name,
                    scene=self.scene.name,
                )
            )
        return out
