"""What the grasp critic sees of a candidate grasp: the hand at its grasp pose against the camera's cloud.

For each grasp (wrist pose ``T_table_wrist``, joints ``q``) and the observed cloud near it (table frame), all in
the grasp's **palm frame** (so the critic is invariant to where the grasp is on the table):

- ``hand`` (B, M, 10): M fixed points of the hand's collision surface (farthest-point sampled once per hand) at
  the grasp pose: position (3) and outward normal (3) in the palm frame, the distance to the nearest cloud point
  (clipped at ``reach_m``, divided by it) and that point's offset along the hand normal (clipped to +-``depth_m``,
  divided by it; negative: the cloud point is behind the hand's surface, i.e. the hand is inside what was seen);
  and, seen from the camera, how far the hand point lies behind the observed surface on its line of sight (the
  cloud point within ``ray_radius_m`` of that line nearest to it in angle; clipped to +-``depth_m``, divided by
  it; positive: hidden behind what the camera saw, where a solid object is) with a flag saying whether such a
  cloud point exists (0 without a camera);
- ``cloud`` (B, P, 5) and ``cloud_mask`` (B, P): the P cloud points nearest to the hand (within ``reach_m`` of a
  hand point; padding masked out): position in the palm frame (3), distance to the nearest hand point and the
  offset along its normal (scaled as above);
- ``glob`` (B, J + 4): the joints scaled to [-1, 1] by the hand's limits, the direction to the camera in the palm
  frame (zeros when unknown) and the share of the P slots filled.

Only the observation enters: the critic never needs the complete scene.
"""

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from cadgrasp.configs import check_fields
from cadgrasp.geometry.sampling import farthest_point_indices
from cadgrasp.kinematics.hand_model import HandModel, rotate_link_vectors, transform_link_points
from cadgrasp.kinematics.point_sets import sample_hand_point_sets
from cadgrasp.kinematics.registry import get_hand


@dataclass(frozen=True)
class FeatureConfig:
    """The critic's view of a grasp (stored in the model's config: a model sees what it was trained on)."""

    hand_points: int = 256
    """M: hand surface points."""
    cloud_points: int = 256
    """P: cloud points nearest to the hand."""
    reach_m: float = 0.04
    """Distances are clipped here [m]; cloud points farther from every hand point are left out."""
    depth_m: float = 0.02
    """Offsets along the hand normals are clipped to +- this [m]."""
    ray_radius_m: float = 0.004
    """A cloud point is on a hand point's line of sight when it lies within this distance of that line [m]."""
    crop_radius_m: float = 0.2
    """At inference, the observed points within this distance of the grasp point [m] are the cloud near it (the
    critic's data stores the same crop, ``data.attempts.AttemptsConfig.cloud_radius_m``)."""
    crop_points: int = 1024
    """...of which at most this many (a seeded random subset)."""

    def __post_init__(self) -> None:
        check_fields(self, "int >= 1", "hand_points", "cloud_points", "crop_points")
        check_fields(self, "> 0", "reach_m", "depth_m", "ray_radius_m", "crop_radius_m", unit="[m]")


HAND_CHANNELS = 10
CLOUD_CHANNELS = 5


def global_channels(num_joints: int) -> int:
    return num_joints + 4


def near_indices(
    points: np.ndarray, centre: np.ndarray, radius_m: float, max_points: int, rng: np.random.Generator
) -> np.ndarray:
    """Sorted indices of the points (N, 3) [m] within ``radius_m`` of ``centre`` (3,), a random ``max_points`` of
    them when there are more: the one crop of what the camera saw near a grasp, for the critic's data
    (``data.attempts``) and its inference (``crop_cloud``)."""
    near = np.flatnonzero(np.linalg.norm(points - centre, axis=1) < radius_m)
    if len(near) > max_points:
        near = np.sort(rng.choice(near, max_points, replace=False))
    return near


def crop_cloud(points_table: np.ndarray, centre: np.ndarray, cfg: FeatureConfig, seed: int = 0) -> np.ndarray:
    """(n, 3) [m] the observed points within ``crop_radius_m`` of ``centre`` (3,), at most ``crop_points``."""
    pts = np.asarray(points_table, dtype=np.float32).reshape(-1, 3)
    near = near_indices(pts, np.asarray(centre, np.float32), cfg.crop_radius_m, cfg.crop_points,
                        np.random.default_rng(seed))  # fmt: skip
    return pts[near]


class CriticFeatures:
    """Builds the critic's inputs for one hand (see the module docstring)."""

    def __init__(self, hand: str, config: FeatureConfig | None = None, device: str | torch.device = "cpu") -> None:
        self.cfg = cfg = config or FeatureConfig()
        self.spec = get_hand(hand)
        self.device = torch.device(device)
        self.model = HandModel(self.spec, device=self.device, dtype=torch.float32)
        ps = sample_hand_point_sets(self.model)
        # FPS at the open pose (the hand's points in one frame), fixed per hand: each slot is always the same point
        links = self.model.forward_kinematics(self.model.default_q(), torch.eye(4, device=self.device)[None])
        open_pts = transform_link_points(links, ps.surface_points, ps.surface_link)[0]
        idx = farthest_point_indices(open_pts.cpu().numpy(), cfg.hand_points, 0)
        idx = torch.as_tensor(np.asarray(idx), device=self.device)
        self.points, self.normals, self.link = ps.surface_points[idx], ps.surface_normals[idx], ps.surface_link[idx]
        self.T_root_palm = self.model.T_root_palm
        self.q_lo, self.q_hi = self.model.q_lower, self.model.q_upper

    @torch.no_grad()
    def __call__(
        self,
        T_table_wrist: np.ndarray,
        q: np.ndarray,
        clouds: list[np.ndarray],
        camera_table: np.ndarray | None = None,
        lines_of_sight: bool = True,
    ) -> dict[str, Tensor]:
        """Inputs for B grasps: ``T_table_wrist`` (B, 4, 4), ``q`` (B, J) [rad], ``clouds`` B arrays (n_b, 3) [m]
        (table frame; each grasp's cloud near it, shared arrays are fine), ``camera_table`` (3,) or (B, 3) [m] or
        None. Returns ``hand`` (B, M, 10), ``cloud`` (B, P, 5), ``cloud_mask`` (B, P) bool, ``glob`` (B, J + 4).
        ``lines_of_sight`` False leaves the two line-of-sight channels 0 (for a critic that reads no points)."""
        cfg, dev = self.cfg, self.device
        B = len(T_table_wrist)
        T_w = torch.as_tensor(np.asarray(T_table_wrist), dtype=torch.float32, device=dev).reshape(B, 4, 4)
        qt = torch.as_tensor(np.asarray(q), dtype=torch.float32, device=dev).reshape(B, -1)
        links = self.model.forward_kinematics(qt, T_w)  # (B, L, 4, 4) T_table_link
        p_tab = transform_link_points(links, self.points, self.link)  # (B, M, 3)
        n_tab = rotate_link_vectors(links, self.normals, self.link)
        T_table_palm = T_w @ self.T_root_palm
        R, t = T_table_palm[:, :3, :3], T_table_palm[:, :3, 3]

        def to_palm(x: Tensor) -> Tensor:  # (B, N, 3) table -> palm frame
            return (x - t[:, None]) @ R

        n = max([len(c) for c in clouds] + [1])
        pad = torch.zeros(B, n, 3, device=dev)
        valid = torch.zeros(B, n, dtype=torch.bool, device=dev)
        for b, c in enumerate(clouds):
            if len(c):
                pad[b, : len(c)] = torch.as_tensor(np.asarray(c, np.float32), device=dev)
                valid[b, : len(c)] = True
        d = torch.cdist(p_tab, pad)  # (B, M, n)
        d = d.masked_fill(~valid[:, None], float("inf"))
        # hand -> cloud
        dh, ih = d.min(2)  # (B, M)
        near_c = torch.gather(pad, 1, ih[..., None].expand(-1, -1, 3))
        off_h = ((near_c - p_tab) * n_tab).sum(-1)
        has = dh < cfg.reach_m  # a hand point with no cloud point within reach has no offset to speak of
        dh = torch.where(has, dh, torch.full_like(dh, cfg.reach_m)).clamp(max=cfg.reach_m)
        off_h = torch.where(has, off_h, torch.zeros_like(off_h)).clamp(-cfg.depth_m, cfg.depth_m)
        c = None  # (B, 3) the camera centre, table frame
        if camera_table is not None:
            c = torch.as_tensor(np.asarray(camera_table, np.float32), device=dev).reshape(-1, 3).expand(B, 3)
        behind = torch.zeros(B, cfg.hand_points, 2, device=dev)
        if c is not None and lines_of_sight:
            vp, vc = p_tab - c[:, None], pad - c[:, None]  # (B, M, 3), (B, n, 3) lines of sight
            rp, rc = vp.norm(dim=-1).clamp(min=1e-6), vc.norm(dim=-1).clamp(min=1e-6)
            cos = torch.einsum("bmk,bnk->bmn", vp / rp[..., None], vc / rc[..., None])
            cos = cos.masked_fill(~valid[:, None], -2.0)
            best, iq = cos.max(2)  # the cloud point nearest in angle to each hand point's line of sight
            lateral = rp * torch.sqrt((1 - best.clamp(max=1) ** 2).clamp(min=0))
            seen = (best > 0) & (lateral < cfg.ray_radius_m)
            depth = (rp - torch.gather(rc, 1, iq)).clamp(-cfg.depth_m, cfg.depth_m) / cfg.depth_m
            behind = torch.stack([torch.where(seen, depth, torch.zeros_like(depth)), seen.float()], -1)
        hand = torch.cat(
            [to_palm(p_tab), n_tab @ R, (dh / cfg.reach_m)[..., None], (off_h / cfg.depth_m)[..., None], behind], -1
        )
        # cloud -> hand: the P cloud points nearest to the hand
        dc, ic = d.min(1)  # (B, n)
        dc = dc.masked_fill(~valid | (dc > cfg.reach_m), float("inf"))
        P = cfg.cloud_points
        k = min(P, n)
        dsel, sel = torch.topk(dc, k, dim=1, largest=False)
        mask = torch.isfinite(dsel)
        c_pts = torch.gather(pad, 1, sel[..., None].expand(-1, -1, 3))
        hi = torch.gather(ic, 1, sel)
        c_hand = torch.gather(p_tab, 1, hi[..., None].expand(-1, -1, 3))
        c_norm = torch.gather(n_tab, 1, hi[..., None].expand(-1, -1, 3))
        off_c = ((c_pts - c_hand) * c_norm).sum(-1).clamp(-cfg.depth_m, cfg.depth_m)
        cloud = torch.cat(
            [to_palm(c_pts), (dsel.clamp(max=cfg.reach_m) / cfg.reach_m)[..., None], (off_c / cfg.depth_m)[..., None]],
            -1,
        )
        cloud = torch.where(mask[..., None], cloud, torch.zeros_like(cloud))
        if k < P:
            cloud = torch.cat([cloud, torch.zeros(B, P - k, CLOUD_CHANNELS, device=dev)], 1)
            mask = torch.cat([mask, torch.zeros(B, P - k, dtype=torch.bool, device=dev)], 1)
        qn = 2 * (qt - self.q_lo) / (self.q_hi - self.q_lo).clamp(min=1e-6) - 1
        cam = torch.zeros(B, 3, device=dev)
        if c is not None:
            v = ((c - t)[:, None] @ R)[:, 0]
            cam = v / v.norm(dim=1, keepdim=True).clamp(min=1e-6)
        glob = torch.cat([qn, cam, mask.float().mean(1, keepdim=True)], 1)
        return {"hand": hand, "cloud": cloud, "cloud_mask": mask, "glob": glob}
