"""Pre-grasp, squeeze and lift waypoints of the lift protocol.

* pre-grasp: fingertips opened ``pregrasp_open_m`` outward along their normals, wrist backed off
  ``pregrasp_backoff_m`` along palm +z (away from the grasping side);
* cover: wrist at the grasp pose, fingers still open; grasp: the grasp's joints;
* squeeze: fingertip targets ``squeeze_m`` inward along their normals with the palm-normal
  component removed (the squeeze acts parallel to the palm);
* lift: ``lift_m`` back along palm +z if the approach axis (palm -z) is within
  ``lift_along_approach_max_deg`` of gravity, else straight up in the table frame.

Fingertip moves (the width mapper, :func:`solve_fingertip_moves`)
-----------------------------------------------------------------
* **Which point**: each fingertip's pad point (``HandSpec.fingertips[k].point`` in its distal body),
  moved along that body's inward pad normal (``.normal``), both taken at the grasp joints. The
  original moves the distal link *origin*; the pad point is where the finger touches the object.
* **Frame**: the hand root frame (the wrist pose does not enter). ``parallel_to_palm`` removes the
  normal's palm-z component and renormalises (the original's ``keep_z`` for the squeeze).
* **Solve**: 20 damped-least-squares steps ``dq = J^T (J J^T + lambda I)^-1 err`` on the stacked
  fingertip positions (3F rows), ``lambda = 1e-4 m^2`` (a few mm of damping: a singular finger moves
  little instead of jumping), ``J`` by forward finite differences of the torch FK (``1e-6`` rad),
  joints clamped to their limits after every step. The original uses 20 plain gradient steps.
* **Check**: the solve is not trusted blindly. :class:`FingertipMove` keeps, per fingertip, the
  requested and the achieved displacement at the solved joints; :meth:`FingertipMove.ok` flags a
  fingertip whose displacement projected on the requested direction is outside
  ``[ratio_min, ratio_max]`` of the request (negative: moved the wrong way; small: stuck at a joint
  limit or singular; large: overshoot). The evaluator reports it per grasp and does not change
  the verdict because of it.
"""

from dataclasses import dataclass

import numpy as np
import torch

from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.kinematics.level_fk import LevelFK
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
    open_move: "FingertipMove"
    """How the pre-grasp opening solve q_grasp -> q_pre moved each fingertip."""
    squeeze_move: "FingertipMove"
    """How the squeeze solve q_grasp -> q_squeeze moved each fingertip."""


@dataclass
class FingertipMove:
    """Requested vs. achieved fingertip displacements of one width-mapper solve, hand root frame.

    F fingertips in ``HandSpec.fingertips`` order (thumb first)."""

    requested_m: np.ndarray
    """(N, F, 3) requested displacement of each pad point [m]."""
    achieved_m: np.ndarray
    """(N, F, 3) displacement at the solved (clamped) joints [m]."""

    @property
    def along_m(self) -> np.ndarray:
        """(N, F) achieved displacement projected on the requested direction [m] (negative = wrong way)."""
        n = self.requested_m / np.linalg.norm(self.requested_m, axis=-1, keepdims=True).clip(1e-12)
        return np.sum(self.achieved_m * n, axis=-1)

    @property
    def ratio(self) -> np.ndarray:
        """(N, F) ``along_m`` over the requested length (1 = exactly as asked)."""
        return self.along_m / np.linalg.norm(self.requested_m, axis=-1).clip(1e-12)

    @property
    def error_m(self) -> np.ndarray:
        """(N, F) distance between the achieved and the requested pad position [m]."""
        return np.linalg.norm(self.achieved_m - self.requested_m, axis=-1)

    def ok(self, ratio_min: float, ratio_max: float) -> np.ndarray:
        """(N, F) bool: the fingertip moved between ``ratio_min`` and ``ratio_max`` of the request."""
        r = self.ratio
        return (r >= ratio_min) & (r <= ratio_max)


def move_fingertips(
    model: HandModel, q: np.ndarray, delta_m: float, parallel_to_palm: bool, iters: int = 20, damping: float = 1e-4
) -> np.ndarray:
    """Joint angles (N, J) whose fingertips sit ``delta_m`` along their inward normals (see
    :func:`solve_fingertip_moves`, which also returns how far they actually moved)."""
    return solve_fingertip_moves(model, q, delta_m, parallel_to_palm, iters, damping)[0]


_KINEMATICS64: dict[int, tuple[object, HandModel, LevelFK]] = {}


def _float64_kinematics(model: HandModel) -> tuple[HandModel, LevelFK]:
    """A float64 CPU ``HandModel`` of ``model``'s hand and its ``LevelFK``, made once per hand spec (22 ms)."""
    spec = model.spec
    hit = _KINEMATICS64.get(id(spec))
    if hit is None or hit[0] is not spec:
        usable = model.dtype == torch.float64 and model.device.type == "cpu"
        m64 = model if usable else HandModel(spec, dtype=torch.float64)
        hit = (spec, m64, LevelFK(m64))  # the spec is kept: its id stays its own
        _KINEMATICS64[id(spec)] = hit
    return hit[1], hit[2]


def solve_fingertip_moves(
    model: HandModel,
    q: np.ndarray,
    delta_m: float | np.ndarray,
    parallel_to_palm: bool | np.ndarray,
    iters: int = 20,
    damping: float = 1e-4,
) -> tuple[np.ndarray, FingertipMove]:
    """Joint angles (N, J) whose fingertip pad points sit ``delta_m`` [m] along their inward normals,
    and the :class:`FingertipMove` (requested vs. achieved) of the solve. See the module docstring.

    ``q`` (N, J) is clamped to the joint limits first. Negative ``delta_m`` opens the hand. ``delta_m`` and
    ``parallel_to_palm`` may be given per row ((N,) arrays): every row is solved on its own, so several requests
    share one batch of forward kinematics (``compute_waypoints`` solves opening and squeeze together).
    ``damping`` [m^2] is the DLS lambda; ``iters`` the number of steps.
    """
    dt = torch.float64
    lo, hi = model.q_lower.to(dt), model.q_upper.to(dt)
    qt = torch.as_tensor(q, dtype=dt).clamp(lo, hi)
    n, J = qt.shape
    delta = torch.as_tensor(np.broadcast_to(np.asarray(delta_m, dtype=np.float64), (n,)).copy(), dtype=dt)
    parallel = torch.as_tensor(np.broadcast_to(np.asarray(parallel_to_palm, dtype=bool), (n,)).copy())
    fk, level_fk = _float64_kinematics(model)

    def tips_normals(qq: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        eye = torch.eye(4, dtype=dt).expand(qq.shape[0], 4, 4)
        return fk.fingertips(level_fk(qq, eye))  # level by level: 7x faster than forward_kinematics, same poses

    with torch.no_grad():
        p0, nrm = tips_normals(qt)
        if parallel.any():
            z = torch.as_tensor(model.spec.T_root_palm_np[:3, 2], dtype=dt)
            flat = nrm - (nrm @ z).unsqueeze(-1) * z
            flat = flat / flat.norm(dim=-1, keepdim=True).clamp_min(1e-9)
            nrm = torch.where(parallel[:, None, None], flat, nrm)
        target = (p0 + delta[:, None, None] * nrm).reshape(n, -1)  # (N, 3F)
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
        p_end = tips_normals(qt)[0]
    move = FingertipMove((target.reshape(n, -1, 3) - p0).numpy(), (p_end - p0).numpy())
    return qt.numpy(), move


def compute_waypoints(model: HandModel, T_table_wrist: np.ndarray, q: np.ndarray, cfg: EvalConfig) -> Waypoints:
    lo, hi = model.q_lower.double().numpy(), model.q_upper.double().numpy()
    q_grasp = np.clip(q, lo, hi)
    # opening and squeeze in one batch (half the forward-kinematics calls; each row is solved on its own)
    N = len(q_grasp)
    delta = np.r_[np.full(N, -cfg.pregrasp_open_m), np.full(N, cfg.squeeze_m)]
    q_both, both = solve_fingertip_moves(
        model, np.r_[q_grasp, q_grasp], delta, np.r_[np.zeros(N, bool), np.ones(N, bool)]
    )
    q_pre, q_squeeze = q_both[:N], q_both[N:]
    open_move = FingertipMove(both.requested_m[:N], both.achieved_m[:N])
    squeeze_move = FingertipMove(both.requested_m[N:], both.achieved_m[N:])
    R_root_palm = model.spec.T_root_palm_np[:3, :3]
    z_palm = T_table_wrist[:, :3, :3] @ R_root_palm[:, 2]  # (N, 3) palm +z in the table frame
    T_pre = T_table_wrist.copy()
    T_pre[:, :3, 3] += cfg.pregrasp_backoff_m * z_palm
    approach = -z_palm
    along = approach @ np.array([0.0, 0.0, -1.0]) > np.cos(np.deg2rad(cfg.lift_along_approach_max_deg))
    lift_dir = np.where(along[:, None], z_palm, np.array([0.0, 0.0, 1.0]))
    T_lift = T_table_wrist.copy()
    T_lift[:, :3, 3] += cfg.lift_m * lift_dir
    return Waypoints(T_pre, T_table_wrist.copy(), T_lift, q_pre, q_grasp, q_squeeze, open_move, squeeze_move)
