"""Hand points in the optimizer's frame from (palm translation, 6-D rotation, joints), one autograd node.

Stage 2 optimizes one IBS at a time with 5 particles: its tensors are tiny, and each torch op costs its dispatch
(several microseconds on a small CPU) twice, forward and in autograd's backward. The palm pose, the kinematic
tree and the point transport were 120 of a step's 176 autograd nodes (LEAP). Here they are one autograd Function
whose backward is written out: the gradient of every carried point is gathered per link (dE/dR_link, dE/dt_link),
pushed up the tree level by level (T_child = T_parent T_local), through each joint's Rodrigues rotation to its
angle, through ``T_palm_root`` to the palm pose and through the symmetric 6-D orthogonalization to its six
numbers. The values of ``rot6d_to_matrix`` + ``LevelFK`` + ``PointCarrier`` up to float rounding (their composition
is the reference of the tests; gradients also checked against finite differences in float64).
"""

import torch
from jaxtyping import Float
from torch import Tensor

from cadgrasp.optimize.fast_fk import LevelFK, PointCarrier

_EPS = 1e-12  # torch.nn.functional.normalize's


def _unit(v: Tensor) -> tuple[Tensor, Tensor]:
    """(unit vector, clamped norm (..., 1)) as ``torch.nn.functional.normalize``."""
    n = v.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    return v / n, n


def _unit_backward(g: Tensor, u: Tensor, n: Tensor) -> Tensor:
    """Gradient wrt v of u = v / |v| (unclamped |v|; the clamp only matters at zero length)."""
    return (g - (g * u).sum(-1, keepdim=True) * u) / n


class HandPoints:
    """Points (B, N, 3) of ``carrier``'s sets for palm translations t (B, 3) [m], 6-D rotations r6 (B, 6) of
    ``T_frame_palm`` and joints q (B, J) [rad], in the frame the palm pose is given in.

    Laid out for few copies: a joint's local rotation is rot + sin(a) rot K + (1 - cos(a)) rot K^2 (no matmul),
    and the points are moved link by link in one batched product over links, (L, 3 B, 3) @ (L, 3, n_max), then
    picked out with one gather (its inverse map gives the backward)."""

    def __init__(self, fk: LevelFK, carrier: PointCarrier, T_palm_root: Tensor) -> None:
        self.fk, self.carrier, self.T_palm_root = fk, carrier, T_palm_root
        self.rotK, self.rotK2 = fk.rot @ fk.K, fk.rot @ fk.K2  # (L, 3, 3)
        self.v1 = (self.rotK @ fk.anchor).squeeze(-1)  # (L, 3): t_loc = pos - sin(a) v1 - (1 - cos(a)) v2
        self.v2 = (self.rotK2 @ fk.anchor).squeeze(-1)
        self.pos = fk.t_fixed - (fk.rot @ fk.anchor).squeeze(-1)
        self.ends = [1]
        for idx, _ in fk.levels:
            self.ends.append(self.ends[-1] + len(idx))
        self._maps: dict[int, tuple[Tensor, Tensor]] = {}

    def maps(self, B: int) -> tuple[Tensor, Tensor]:
        """For B particles: (B N 3,) positions in the flat (L', B, 3, n_max) moved groups of every output value,
        and (L' B 3 n_max,) the output value of every group position (B N 3: an appended zero, an empty slot)."""
        if B not in self._maps:
            c = self.carrier
            dev = c.slot.device
            n, L = c.n_max, c.num_links
            link, pos = c.slot // n, c.slot % n  # (N,)
            b = torch.arange(B, device=dev)[:, None, None]
            xyz = torch.arange(3, device=dev)[None, None, :]
            flat = ((link[None, :, None] * B + b) * 3 + xyz) * n + pos[None, :, None]  # (B, N, 3)
            flat = flat.reshape(-1)
            inverse = torch.full((L * B * 3 * n,), flat.numel(), device=dev)
            inverse[flat] = torch.arange(flat.numel(), device=dev)
            self._maps[B] = (flat, inverse)
        return self._maps[B]

    def __call__(
        self, t: Float[Tensor, "B 3"], r6: Float[Tensor, "B 6"], q: Float[Tensor, "B J"]
    ) -> Float[Tensor, "B N 3"]:
        return _HandPointsFn.apply(t, r6, q, self)


class _HandPointsFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, t: Tensor, r6: Tensor, q: Tensor, hp: HandPoints) -> Tensor:  # type: ignore[override]
        fk, c = hp.fk, hp.carrier
        B, Lc = t.shape[0], c.num_links
        # symmetric 6-D orthogonalization, as geometry.rot6d.rot6d_to_matrix
        x, nx = _unit(r6[:, :3])
        y, ny = _unit(r6[:, 3:])
        m, nm = _unit(x + y)
        o, no = _unit(x - y)
        x2, nx2 = _unit(m + o)
        y2, ny2 = _unit(m - o)
        z, nz = _unit(torch.linalg.cross(x2, y2, dim=-1))
        T_palm = torch.zeros(B, 4, 4, dtype=t.dtype, device=t.device)
        T_palm[:, :3, :3] = torch.stack([x2, y2, z], -1)
        T_palm[:, :3, 3] = t
        T_palm[:, 3, 3] = 1.0
        # kinematic tree, as LevelFK, keeping the local transforms and the poses in tree order
        a = (q.index_select(1, fk.q_index) - fk.ref) * fk.jointed  # (B, L)
        s, c1 = torch.sin(a), 1 - torch.cos(a)
        T_loc = torch.zeros(B, fk.num_links, 4, 4, dtype=q.dtype, device=q.device)
        T_loc[..., :3, :3] = hp.rotK * s[..., None, None] + hp.rotK2 * c1[..., None, None] + fk.rot
        T_loc[..., :3, 3] = hp.pos - hp.v1 * s[..., None] - hp.v2 * c1[..., None]
        T_loc[..., 3, 3] = 1.0
        done = fk.compose(T_loc, T_palm @ hp.T_palm_root)  # (B, L, 4, 4) in tree order
        T = done.index_select(1, fk.inverse_order)[:, :Lc].transpose(0, 1)  # (L', B, 4, 4) by link index
        R = T[..., :3, :3].reshape(Lc, B * 3, 3)
        world = torch.baddbmm(T[..., :3, 3].reshape(Lc, B * 3, 1), R, c.grouped)  # (L', 3 B, n_max)
        flat, _ = hp.maps(B)
        pts = world.reshape(-1).index_select(0, flat).view(B, -1, 3)
        ctx.hp, ctx.num_joints = hp, q.shape[1]
        ctx.save_for_backward(x, nx, y, ny, m, nm, o, no, x2, nx2, y2, ny2, z, nz, T_loc, done, s, c1)
        return pts

    @staticmethod
    def backward(ctx, g_pts: Tensor):  # type: ignore[override]
        hp = ctx.hp
        fk, c = hp.fk, hp.carrier
        x, nx, y, ny, m, nm, o, no, x2, nx2, y2, ny2, z, nz, T_loc, done, s, c1 = ctx.saved_tensors
        B, L, Lc = g_pts.shape[0], fk.num_links, c.num_links
        # points -> per-link dE/dR, dE/dt (p = R x_local + t), as (L', 3 B, n_max) groups
        _, inverse = hp.maps(B)
        zero = torch.zeros(1, dtype=g_pts.dtype, device=g_pts.device)
        g_world = torch.cat([g_pts.reshape(-1), zero]).index_select(0, inverse).view(Lc, B * 3, c.n_max)
        G_link = torch.zeros(L, B, 4, 4, dtype=g_pts.dtype, device=g_pts.device)
        # against the transposed view of the (L', 3, n_max) points: 2x faster in MKL than a contiguous (L', n_max, 3)
        G_link[:Lc, :, :3, :3] = torch.bmm(g_world, c.grouped.transpose(1, 2)).view(Lc, B, 3, 3)
        G_link[:Lc, :, :3, 3] = g_world.sum(-1).view(Lc, B, 3)
        # down the tree, deepest level first: T_child = T_parent T_loc
        G = G_link.transpose(0, 1).index_select(1, fk.order)  # (B, L, 4, 4) in tree order, as ``done``
        G_loc = torch.zeros(B, L, 4, 4, dtype=g_pts.dtype, device=g_pts.device)  # in link order
        for lv in range(len(fk.levels) - 1, -1, -1):
            idx, parent_pos = fk.levels[lv]
            G_child = G[:, hp.ends[lv] : hp.ends[lv + 1]]
            G_loc[:, idx] = done.index_select(1, parent_pos).transpose(-1, -2) @ G_child
            G = G.index_add(1, parent_pos, G_child @ T_loc.index_select(1, idx).transpose(-1, -2))
        # local transforms -> joint angles: R_loc = rot + sin(a) rot K + (1 - cos(a)) rot K^2,
        # t_loc = pos - sin(a) v1 - (1 - cos(a)) v2
        cos_a, sin_a = (1 - c1)[..., None], s[..., None]
        dR = hp.rotK * cos_a[..., None] + hp.rotK2 * sin_a[..., None]  # dR_loc / da
        dt = hp.v1 * cos_a + hp.v2 * sin_a  # -dt_loc / da
        g_a = (G_loc[..., :3, :3] * dR).sum((-1, -2)) - (G_loc[..., :3, 3] * dt).sum(-1)
        g_a = g_a * fk.jointed  # (B, L)
        g_q = torch.zeros(B, ctx.num_joints, dtype=g_a.dtype, device=g_a.device).index_add_(1, fk.q_index, g_a)
        # root -> palm: T_root = T_palm T_palm_root
        G_palm = G[:, 0] @ hp.T_palm_root.transpose(-1, -2)
        g_t, gR = G_palm[:, :3, 3], G_palm[:, :3, :3]
        g_cross = _unit_backward(gR[..., 2], z, nz)
        g_x2 = gR[..., 0] + torch.linalg.cross(y2, g_cross, dim=-1)
        g_y2 = gR[..., 1] + torch.linalg.cross(g_cross, x2, dim=-1)
        g_m_plus_o, g_m_minus_o = _unit_backward(g_x2, x2, nx2), _unit_backward(g_y2, y2, ny2)
        g_x_plus_y = _unit_backward(g_m_plus_o + g_m_minus_o, m, nm)
        g_x_minus_y = _unit_backward(g_m_plus_o - g_m_minus_o, o, no)
        g_x = _unit_backward(g_x_plus_y + g_x_minus_y, x, nx)
        g_y = _unit_backward(g_x_plus_y - g_x_minus_y, y, ny)
        return g_t, torch.cat([g_x, g_y], -1), g_q, None
