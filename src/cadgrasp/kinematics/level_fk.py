"""Forward kinematics level by level of the kinematic tree, with few torch ops.

``HandModel.forward_kinematics`` walks the links one by one (about 20 small ops per jointed link, forward and
backward). Here the same kinematics is evaluated level by level: all joint rotations at once (Rodrigues with
precomputed axis matrices), all local link transforms at once, then one batched matmul per tree depth. Same frames
and values as ``HandModel`` (tested against it); only the op count differs. Stage 2's inner loop and the
evaluator's fingertip solve use it.
"""

import torch
from torch import Tensor

from cadgrasp.errors import InputError
from cadgrasp.kinematics.hand_model import HandModel


class LevelFK:
    """Link poses ``T_world_link`` (B, L, 4, 4) of ``model`` for joints q (B, J) and root poses (B, 4, 4)."""

    def __init__(self, model: HandModel) -> None:
        dev, dt = model.device, model.dtype
        links = model.links
        L = len(links)
        depth = [0] * L
        for i, lk in enumerate(links):  # parents come first
            depth[i] = 0 if lk.parent < 0 else depth[lk.parent] + 1
        if sum(lk.parent < 0 for lk in links) != 1 or links[0].parent >= 0:
            raise InputError(
                f"hand {model.spec.name!r}: expected exactly one root link, listed first; fix the hand spec"
            )
        self.num_links = L
        self.levels: list[tuple[Tensor, Tensor]] = []  # per depth >= 1: (link indices, parent positions in order)
        order = [0]
        for d in range(1, max(depth) + 1):
            idx = [i for i in range(L) if depth[i] == d]
            pos_of = {link: k for k, link in enumerate(order)}
            self.levels.append(
                (
                    torch.tensor(idx, device=dev),
                    torch.tensor([pos_of[links[i].parent] for i in idx], device=dev),
                )
            )
            order += idx
        self.inverse_order = torch.argsort(torch.tensor(order, device=dev))
        self.order = torch.tensor(order, device=dev)
        # joint rotation of link i: I + sin(a) K_i + (1 - cos(a)) K_i^2, K_i = [axis_i]_x (zero for fixed links)
        ax = model._axis
        K = torch.zeros(L, 3, 3, device=dev, dtype=dt)
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -ax[:, 2], ax[:, 1], -ax[:, 0]
        K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = ax[:, 2], -ax[:, 1], ax[:, 0]
        self.K, self.K2 = K, K @ K
        self.jointed = torch.tensor([lk.q_index >= 0 for lk in links], device=dev)
        self.q_index = torch.tensor([max(lk.q_index, 0) for lk in links], device=dev)
        self.ref = torch.where(self.jointed, model._ref, torch.zeros_like(model._ref))
        self.rot, self.anchor = model._rot, model._anchor.unsqueeze(-1)  # (L, 3, 3), (L, 3, 1)
        self.t_fixed = model._pos + (self.rot @ self.anchor).squeeze(-1)

    def __call__(self, q: Tensor, T_world_root: Tensor) -> Tensor:
        B = q.shape[0]
        # index_select, not x[:, idx]: the same values, and its backward (index_add) is cheaper than indexing's
        a = (q.index_select(1, self.q_index) - self.ref) * self.jointed  # (B, L); zero for fixed links
        s, c1 = torch.sin(a)[..., None, None], (1 - torch.cos(a))[..., None, None]
        Rj = torch.eye(3, device=q.device, dtype=q.dtype) + s * self.K + c1 * self.K2  # (B, L, 3, 3)
        # local transform: R = rot Rj, t = pos + rot (anchor - Rj anchor) = (pos + rot anchor) - R anchor
        R_loc = self.rot @ Rj
        t_loc = self.t_fixed - (R_loc @ self.anchor).squeeze(-1)
        bottom = torch.zeros(B, self.num_links, 1, 4, device=q.device, dtype=q.dtype)
        bottom[..., 3] = 1.0
        T_loc = torch.cat([torch.cat([R_loc, t_loc.unsqueeze(-1)], -1), bottom], -2)  # (B, L, 4, 4)
        return self.compose(T_loc, T_world_root).index_select(1, self.inverse_order)

    def compose(self, T_loc: Tensor, T_world_root: Tensor) -> Tensor:
        """Poses (B, L, 4, 4) of every link in tree order (``order``: the root, then depth by depth) from local
        transforms T_loc (B, L, 4, 4) by link index and root poses (B, 4, 4): one batched matmul per depth."""
        done = T_world_root.unsqueeze(1)  # (B, 1, 4, 4): poses in self.order so far
        for idx, parent_pos in self.levels:
            done = torch.cat([done, done.index_select(1, parent_pos) @ T_loc.index_select(1, idx)], 1)
        return done
