"""Pre-grasp, squeeze and lift waypoints of the lift protocol.

* pre-grasp: fingertips opened ``pregrasp_open_m`` outward along their normals, wrist backed off
  ``pregrasp_backoff_m`` along palm +z (away from the grasping side);
* cover: wrist at the grasp pose, fingers still open; grasp: the grasp's joints;
* squeeze: fingertip targets ``squeeze_m`` inward along their normals with the palm-normal
  component removed (the squeeze acts parallel to the palm);
* lift: ``lift_m`` back along palm +z if the approach axis (palm -z) is within
  ``lift_along_approach_max_deg`` of gravity, else straight up in the table frame.

The fingertip moves are solved by a width mapper: damped least squares on the fingertip
positions (finite-difference Jacobian of the torch FK), clamped to the joint limits each step.
"""

from dataclasses import dataclass

import numpy as np
import torch

from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.sim_eval.config import EvalConfig


@dataclass
class Waypoints:
    """Per grasp (N of them), in the table frame; joint vectors in the spec's order."""

    T_pre: np.ndarray  # (N, 4, 4) root pose at the pre-grasp
    T_grasp: np.ndarray  # (N, 4, 4)
    T_lift: np.ndarray  # (N, 4, 4)
    q_pre: np.ndarray  # (N, J)
    q_grasp: np.ndarray  # (N, J) clamped to the joint limits
    q_squeeze: np.ndarray  # (N, J)


def move_fingertips(
    model: HandModel, q: np.ndarray, delta_m: float, parallel_to_palm: bool, iters: int = 20, damping: float = 1e-4
) -> np.ndarray:
    """Joint angles (N, J) whose fingertips sit ``delta_m`` along their inward normals.

    Negative ``delta_m`` opens the hand. Solved in the root frame, so the wrist pose is irrelevant.
    """
    dt = torch.float64
    lo, hi = model.q_lower.to(dt), model.q_upper.to(dt)
    qt = torch.as_tensor(q, dtype=dt).clamp(lo, hi)
    n, J = qt.shape
    fk = model if model.dtype == dt else HandModel(model.spec, dtype=dt)

    def tips_normals(qq: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        eye = torch.eye(4, dtype=dt).expand(qq.shape[0], 4, 4)
        return fk.fingertips(fk.forward_kinematics(qq, eye))

    with torch.no_grad():
        p0, nrm = tips_normals(qt)
        if parallel_to_palm:
            z = torch.as_tensor(model.spec.T_root_palm_np[:3, 2], dtype=dt)
            nrm = nrm - (nrm @ z).unsqueeze(-1) * z
            nrm = nrm / nrm.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        target = (p0 + delta_m * nrm).reshape(n, -1)  # (N, 3F)
        eps = 1e-6
        for _ in range(iters):
            batch = qt.unsqueeze(1).repeat(1, J + 1, 1)  # (N, J+1, J)
            batch[:, 1:] += eps * torch.eye(J, dtype=dt)
            p = tips_normals(batch.reshape(-1, J))[0].reshape(n, J + 1, -1)
            err = target - p[:, 0]  # (N, 3F)
            Jac = ((p[:, 1:] - p[:, :1]) / eps).transpose(1, 2)  # (N, 3F, J)
            A = Jac @ Jac.transpose(1, 2) + damping * torch.eye(Jac.shape[1], dtype=dt)
            dq = (Jac.transpose(1, 2) @ torch.linalg.solve(A, err.unsqueeze(-1))).squeeze(-1)
            qt = (qt + dq).clamp(lo, hi)
    return qt.numpy()


def compute_waypoints(model: HandModel, T_table_wrist: np.ndarray, q: np.ndarray, cfg: EvalConfig) -> Waypoints:
    lo, hi = model.q_lower.double().numpy(), model.q_upper.double().numpy()
    q_grasp = np.clip(q, lo, hi)
    q_pre = move_fingertips(model, q_grasp, -cfg.pregrasp_open_m, parallel_to_palm=False)
    q_squeeze = move_fingertips(model, q_grasp, cfg.squeeze_m, parallel_to_palm=True)
    R_root_palm = model.spec.T_root_palm_np[:3, :3]
    z_palm = T_table_wrist[:, :3, :3] @ R_root_palm[:, 2]  # (N, 3) palm +z in the table frame
    T_pre = T_table_wrist.copy()
    T_pre[:, :3, 3] += cfg.pregrasp_backoff_m * z_palm
    approach = -z_palm
    along = approach @ np.array([0.0, 0.0, -1.0]) > np.cos(np.deg2rad(cfg.lift_along_approach_max_deg))
    lift_dir = np.where(along[:, None], z_palm, np.array([0.0, 0.0, 1.0]))
    T_lift = T_table_wrist.copy()
    T_lift[:, :3, 3] += cfg.lift_m * lift_dir
    return Waypoints(T_pre, T_table_wrist.copy(), T_lift, q_pre, q_grasp, q_squeeze)
