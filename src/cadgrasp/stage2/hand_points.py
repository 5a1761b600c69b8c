"""Hand points in the optimizer's frame from (palm translation, 6-D rotation, joints), one autograd node.

Stage 2 optimizes one IBS at a time with 5 particles: its tensors are tiny, and each torch op costs its dispatch
(several microseconds on a small CPU) twice, forward and in autograd's backward. The palm pose, the kinematic
tree and the point transport were 120 of a step's 176 autograd nodes (LEAP). Here they are one autograd Function
whose backward is written out, as a rigid-body Jacobian transpose: per link the force f = sum g and the moment
sum x X g of its points' gradients g (world frame), summed over each link's subtree with one product by a 0/1
subtree matrix; a revolute joint with world axis w through p gets dE/da = w . (moment - p X force), the palm
translation the total force, and the palm rotation the total torque about the palm origin, taken back through the
symmetric 6-D orthogonalization (its three normalized pairs stacked) to its six numbers. Forward and backward are
176 torch ops for LEAP (243 with the earlier level-by-level backward). The values of ``rot6d_to_matrix`` +
``LevelFK`` + ``PointCarrier`` up to float rounding (their composition is the reference of the tests; gradients
also checked against finite differences in float64).
"""

import torch
from jaxtyping import Float
from torch import Tensor

from cadgrasp.stage2.fast_fk import LevelFK, PointCarrier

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
        self._maps: dict[int, tuple[Tensor, Tensor]] = {}
        # subtree[i, d] = 1 when link d (of the carrier's) hangs below link i or is link i: a joint turns every
        # point of its subtree
        L, Lc = fk.num_links, carrier.num_links
        order = fk.order.tolist()
        parent = [-1] * L
        for idx, parent_pos in fk.levels:
            for i, pp in zip(idx.tolist(), parent_pos.tolist()):
                parent[i] = order[pp]
        subtree = torch.zeros(L, Lc, dtype=fk.rot.dtype, device=fk.rot.device)
        for d in range(Lc):
            i = d
            while i >= 0:
                subtree[i, d] = 1.0
                i = parent[i]
        self.subtree = subtree
        # (C flattened (9), f (3)) -> (moment sum x X g, f): (x X g)_0 = C[2, 1] - C[1, 2], and so on
        mf = torch.zeros(12, 6, dtype=fk.rot.dtype, device=fk.rot.device)
        for k, (a, b) in enumerate(((2, 1), (0, 2), (1, 0))):
            mf[3 * a + b, k], mf[3 * b + a, k] = 1.0, -1.0
        mf[9:, 3:] = torch.eye(3)
        self.moment_force = mf
        dt = fk.rot.dtype
        # (a, b) -> (a + b, a - b) on stacked pairs; (a, b) -> (a, -b)
        self.sum_diff = torch.tensor([[1.0, 1.0], [1.0, -1.0]], dtype=dt, device=fk.rot.device)
        self.cross_sign = torch.tensor([[1.0], [-1.0]], dtype=dt, device=fk.rot.device)
        # (L, 3, 1) joint axes in the link frames, from K = [axis]_x (zero for fixed links)
        self.axis = torch.stack([fk.K[:, 2, 1], fk.K[:, 0, 2], fk.K[:, 1, 0]], -1).unsqueeze(-1)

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
        # (pairs stacked as (B, 2, 3): x, y -> m, o = unit(x + y), unit(x - y) -> x2, y2 = unit(m + o), unit(m - o))
        H = hp.sum_diff
        xy, n_xy = _unit(r6.view(B, 2, 3))
        mo, n_mo = _unit(H @ xy)
        xy2, n_xy2 = _unit(H @ mo)
        x2, y2 = xy2[:, 0], xy2[:, 1]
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
        T_all = done.index_select(1, fk.inverse_order)  # (B, L, 4, 4) by link index
        T = T_all[:, :Lc].transpose(0, 1)  # (L', B, 4, 4)
        R = T[..., :3, :3].reshape(Lc, B * 3, 3)
        world = torch.baddbmm(T[..., :3, 3].reshape(Lc, B * 3, 1), R, c.grouped)  # (L', 3 B, n_max)
        flat, _ = hp.maps(B)
        pts = world.reshape(-1).index_select(0, flat).view(B, -1, 3)
        ctx.hp, ctx.num_joints = hp, q.shape[1]
        ctx.save_for_backward(xy, n_xy, mo, n_mo, xy2, n_xy2, z, nz, T_all, world, t)
        return pts

    @staticmethod
    def backward(ctx, g_pts: Tensor):  # type: ignore[override]
        hp = ctx.hp
        fk, c = hp.fk, hp.carrier
        xy, n_xy, mo, n_mo, xy2, n_xy2, z, nz, T_all, world, t = ctx.saved_tensors
        B, L, Lc = g_pts.shape[0], fk.num_links, c.num_links
        # points -> per link the force f = sum g and the moment sum x X g (world frame, x the point), from the
        # (L', B, 3, n_max) groups (an empty slot has g = 0), then summed over each link's subtree
        _, inverse = hp.maps(B)
        zero = torch.zeros(1, dtype=g_pts.dtype, device=g_pts.device)
        g_world = torch.cat([g_pts.reshape(-1), zero]).index_select(0, inverse).view(Lc, B, 3, c.n_max)
        x_world = world.view(Lc, B, 3, c.n_max)
        # sum g x^T per link as one batched product (C[j, i] = sum g_j x_i: the moment is its antisymmetric part)
        C = (g_world @ x_world.transpose(-1, -2)).view(Lc, B, 9)
        per_link = torch.cat([C, g_world.sum(-1)], -1) @ hp.moment_force  # (L', B, 6)
        sub = (hp.subtree @ per_link.reshape(Lc, B * 6)).view(L, B, 6).transpose(0, 1)  # (B, L, 6)
        moment, force = sub[..., :3], sub[..., 3:]
        # a revolute joint moves a point x of its subtree by w X (x - p) per radian (w its world axis, p a point
        # on it: the link's anchor): dE/da = w . (sum x X g - p X sum g)
        R_link, t_link = T_all[..., :3, :3], T_all[..., :3, 3]
        w = (R_link @ hp.axis).squeeze(-1)  # (B, L, 3)
        p = (R_link @ fk.anchor).squeeze(-1) + t_link
        g_a = (w * (moment - torch.linalg.cross(p, force, dim=-1))).sum(-1) * fk.jointed  # (B, L)
        g_q = torch.zeros(B, ctx.num_joints, dtype=g_a.dtype, device=g_a.device).index_add_(1, fk.q_index, g_a)
        # the palm pose: dE/dt = sum g; a rotation dR = [d] X R turns every point about t, dE = d . tau with
        # tau = sum (x - t) X g, which dE/dR = 1/2 [tau]_x R reproduces on every rotation (r6 -> R lands on SO(3),
        # so only these directions reach r6)
        g_t, tau = force[:, 0], moment[:, 0] - torch.linalg.cross(t, force[:, 0], dim=-1)
        R_palm = torch.cat([xy2, z.unsqueeze(1)], 1)  # (B, 3 columns, 3)
        gR = 0.5 * torch.linalg.cross(tau.unsqueeze(1).expand_as(R_palm), R_palm, dim=-1)  # columns of dE/dR
        # back through z = unit(x2 X y2), then the three stacked pairs (H is its own transpose)
        g_cross = _unit_backward(gR[:, 2], z, nz).unsqueeze(1).expand(-1, 2, -1)
        swapped = xy2.flip(1) * hp.cross_sign  # (y2, -x2): d(x2 X y2) . g = (y2 X g) . dx2 + (g X x2) . dy2
        g_xy2 = gR[:, :2] + torch.linalg.cross(swapped, g_cross, dim=-1)
        H = hp.sum_diff
        g_xy = _unit_backward(H @ _unit_backward(H @ _unit_backward(g_xy2, xy2, n_xy2), mo, n_mo), xy, n_xy)
        return g_t, g_xy.reshape(B, 6), g_q, None
