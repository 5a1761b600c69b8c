"""Differentiable batched forward kinematics of a hand, built from its MuJoCo model.

Frames: ``T_world_root`` is the pose of the hand's root body (the grasp files'
wrist) in any world frame (usually the table frame); link poses come out in
that same frame. Gradients flow to the joint angles and to ``T_world_root``.
MuJoCo's ``mj_kinematics`` is the test oracle (``tests/test_hand_model.py``).
"""

from dataclasses import dataclass

import mujoco
import numpy as np
import torch
from jaxtyping import Float
from torch import Tensor

from cadgrasp.errors import CadGraspError, UnknownNameError
from cadgrasp.geometry.rotations import axis_angle_to_matrix_torch, quat_to_matrix
from cadgrasp.kinematics.mjcf import load_hand_model
from cadgrasp.kinematics.registry import get_hand
from cadgrasp.kinematics.spec import HandSpec


@dataclass(frozen=True)
class _Link:
    name: str
    parent: int  # index into links, -1 for the root
    q_index: int  # index into the spec's joint order, -1 for a fixed link
    body_id: int


class HandModel:
    """Torch FK for one hand on one device/dtype.

    ``links`` are the hand's bodies in MuJoCo order (parents before children), L of them.
    """

    def __init__(
        self,
        hand: str | HandSpec,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.spec = get_hand(hand)
        self.mj_model: mujoco.MjModel = load_hand_model(self.spec)
        self.device = torch.device(device)
        self.dtype = dtype
        m = self.mj_model
        root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, self.spec.root_body)
        if root < 0:
            raise CadGraspError(f"hand {self.spec.name!r}: root body {self.spec.root_body!r} not in MJCF")
        hinge_of_body: dict[int, int] = {}
        for j in range(m.njnt):
            jt = m.jnt_type[j]
            b = int(m.jnt_bodyid[j])
            if jt == mujoco.mjtJoint.mjJNT_FREE:
                if b != root:
                    raise CadGraspError(f"hand {self.spec.name!r}: free joint on a non-root body")
                continue
            if jt != mujoco.mjtJoint.mjJNT_HINGE:
                raise CadGraspError(f"hand {self.spec.name!r}: only hinge joints are supported in fingers")
            if b in hinge_of_body:
                raise CadGraspError(f"hand {self.spec.name!r}: body {m.body(b).name!r} has two joints")
            hinge_of_body[b] = j
        mj_joint_names = [m.joint(j).name for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        if sorted(mj_joint_names) != sorted(self.spec.joint_names):
            raise CadGraspError(
                f"hand {self.spec.name!r}: spec joints {self.spec.joint_names} differ from MJCF hinges {mj_joint_names}"
            )
        links: list[_Link] = []
        index_of_body: dict[int, int] = {}
        pos, rot, axis, anchor, ref = [], [], [], [], []
        for b in range(1, m.nbody):
            if b != root and not self._descends(m, b, root):
                continue
            parent = -1 if b == root else index_of_body[int(m.body_parentid[b])]
            j = hinge_of_body.get(b, -1)
            qi = self.spec.joint_index(m.joint(j).name) if j >= 0 else -1
            index_of_body[b] = len(links)
            links.append(_Link(m.body(b).name, parent, qi, b))
            pos.append(m.body_pos[b])
            rot.append(quat_to_matrix(m.body_quat[b]))
            axis.append(m.jnt_axis[j] if j >= 0 else np.zeros(3))
            anchor.append(m.jnt_pos[j] if j >= 0 else np.zeros(3))
            ref.append(m.qpos0[m.jnt_qposadr[j]] if j >= 0 else 0.0)
        self.links = links
        self.link_names = tuple(lk.name for lk in links)
        kw = dict(device=self.device, dtype=dtype)
        self._pos = torch.tensor(np.array(pos), **kw)  # (L, 3)
        self._rot = torch.tensor(np.array(rot), **kw)  # (L, 3, 3)
        self._axis = torch.tensor(np.array(axis), **kw)  # (L, 3)
        self._anchor = torch.tensor(np.array(anchor), **kw)  # (L, 3)
        self._ref = torch.tensor(np.array(ref), **kw)  # (L,)
        lo = np.zeros(self.spec.num_joints)
        hi = np.zeros(self.spec.num_joints)
        for lk in links:
            if lk.q_index >= 0:
                j = hinge_of_body[lk.body_id]
                if not m.jnt_limited[j]:
                    raise CadGraspError(f"hand {self.spec.name!r}: joint {m.joint(j).name!r} has no limits")
                lo[lk.q_index], hi[lk.q_index] = m.jnt_range[j]
        self.q_lower = torch.tensor(lo, **kw)
        """(J,) lower joint limits [rad] from the MJCF, in the spec's joint order."""
        self.q_upper = torch.tensor(hi, **kw)
        self.T_root_palm = torch.tensor(self.spec.T_root_palm_np, **kw)

    @staticmethod
    def _descends(m: mujoco.MjModel, b: int, root: int) -> bool:
        while b > 0:
            b = int(m.body_parentid[b])
            if b == root:
                return True
        return False

    def link_index(self, name: str) -> int:
        try:
            return self.link_names.index(name)
        except ValueError:
            raise UnknownNameError(f"link of hand {self.spec.name!r}", name, self.link_names) from None

    def default_q(self, batch: int = 1) -> Float[Tensor, "B J"]:
        q = torch.tensor(self.spec.default_open_q, device=self.device, dtype=self.dtype)
        return q.expand(batch, -1).clone()

    def forward_kinematics(
        self, q: Float[Tensor, "B J"], T_world_root: Float[Tensor, "B 4 4"]
    ) -> Float[Tensor, "B L 4 4"]:
        """Poses ``T_world_link`` of every link for joint angles q [rad] and root poses."""
        if q.ndim != 2 or q.shape[1] != self.spec.num_joints:
            raise CadGraspError(f"q must have shape (B, {self.spec.num_joints}), got {tuple(q.shape)}")
        if T_world_root.shape != (q.shape[0], 4, 4):
            raise CadGraspError(f"T_world_root must have shape ({q.shape[0]}, 4, 4), got {tuple(T_world_root.shape)}")
        Rs: list[Tensor] = []
        ts: list[Tensor] = []
        for i, lk in enumerate(self.links):
            if lk.parent < 0:
                R = T_world_root[:, :3, :3]
                t = T_world_root[:, :3, 3]
            else:
                Rp, tp = Rs[lk.parent], ts[lk.parent]
                R = Rp @ self._rot[i]
                t = tp + Rp @ self._pos[i]
                if lk.q_index >= 0:
                    angle = q[:, lk.q_index] - self._ref[i]  # (B,)
                    Rj = axis_angle_to_matrix_torch(self._axis[i].expand(q.shape[0], 3), angle)
                    a = self._anchor[i]
                    t = t + R @ a - (R @ Rj) @ a
                    R = R @ Rj
            Rs.append(R)
            ts.append(t)
        R_all = torch.stack(Rs, 1)  # (B, L, 3, 3)
        t_all = torch.stack(ts, 1)  # (B, L, 3)
        bottom = torch.zeros(q.shape[0], len(self.links), 1, 4, device=q.device, dtype=q.dtype)
        bottom[..., 0, 3] = 1.0
        return torch.cat([torch.cat([R_all, t_all.unsqueeze(-1)], -1), bottom], -2)

    def palm_pose(self, T_world_root: Float[Tensor, "B 4 4"]) -> Float[Tensor, "B 4 4"]:
        """``T_world_palm`` = ``T_world_root @ T_root_palm``."""
        return T_world_root @ self.T_root_palm

    def root_from_palm(self, T_world_palm: Float[Tensor, "B 4 4"]) -> Float[Tensor, "B 4 4"]:
        """``T_world_root`` = ``T_world_palm @ inv(T_root_palm)``."""
        return T_world_palm @ torch.linalg.inv(self.T_root_palm)

    def fingertips(self, link_poses: Float[Tensor, "B L 4 4"]) -> tuple[Float[Tensor, "B F 3"], Float[Tensor, "B F 3"]]:
        """Fingertip pad points and inward unit normals (world frame), thumb first."""
        idx = [self.link_index(t.body) for t in self.spec.fingertips]
        p = torch.tensor([t.point for t in self.spec.fingertips], device=self.device, dtype=self.dtype)
        n = torch.tensor([t.normal for t in self.spec.fingertips], device=self.device, dtype=self.dtype)
        T = link_poses[:, idx]  # (B, F, 4, 4)
        pts = (T[..., :3, :3] @ p.unsqueeze(-1)).squeeze(-1) + T[..., :3, 3]
        nrm = (T[..., :3, :3] @ n.unsqueeze(-1)).squeeze(-1)
        return pts, nrm

    def to(self, device: str | torch.device) -> "HandModel":
        return HandModel(self.spec, device=device, dtype=self.dtype)


def transform_link_points(
    link_poses: Float[Tensor, "B L 4 4"], points_link: Float[Tensor, "N 3"], link_index: Tensor
) -> Float[Tensor, "B N 3"]:
    """Carry points given in their link frames (``link_index`` (N,) long) to the world frame."""
    T = link_poses[:, link_index]  # (B, N, 4, 4)
    return (T[..., :3, :3] @ points_link.unsqueeze(-1)).squeeze(-1) + T[..., :3, 3]


def rotate_link_vectors(
    link_poses: Float[Tensor, "B L 4 4"], vectors_link: Float[Tensor, "N 3"], link_index: Tensor
) -> Float[Tensor, "B N 3"]:
    """Rotate vectors (e.g. normals) given in their link frames to the world frame."""
    R = link_poses[:, link_index, :3, :3]
    return (R @ vectors_link.unsqueeze(-1)).squeeze(-1)
