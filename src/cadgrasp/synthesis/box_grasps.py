"""Hand-designed top grasps of an upright box: a small explicit optimization, not a synthesis pipeline.

The palm faces down above the box with its x axis (towards the fingers) along the box's x axis; the pads
of the non-thumb fingers are pulled onto the box's +x face and the thumb pad onto its -x face, ``depth``
below the top, pads facing the faces, while hand surface points and the points of the hand's cover (the
geometry the judge checks, ``kinematics.cover``) are pushed out of the box and above the table and links of
different fingers are pushed out of each other (``kinematics.self_contact``). Used for the bundled example
grasps and for oracle-benchmark grasp sets (every such grasp is then checked in the simulator).
"""

import numpy as np
import torch

from cadgrasp.errors import InputError
from cadgrasp.geometry.rotations import quat_to_matrix
from cadgrasp.kinematics import HandModel, sample_hand_point_sets, transform_link_points
from cadgrasp.kinematics.self_contact import link_polytopes, self_penetration_energy_exact
from cadgrasp.structures import GraspSet, PrimitiveAsset, SceneObject


def _box_sdf(p: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    q = p.abs() - half
    return q.clamp_min(0).norm(dim=-1) + q.max(dim=-1).values.clamp_max(0)


def design_top_grasp(
    hand: str,
    box: SceneObject,
    depth: float = 0.02,
    iters: int = 1500,
    seed: int = 0,
    verbose: bool = False,
    fingers: tuple[int, ...] | None = None,
    self_weight: float = 100.0,
) -> GraspSet:
    """One grasp of an upright box (its local z axis vertical), in the table frame. ``fingers``: the fingertips
    (``HandSpec.fingertips`` order, thumb first) pulled onto the faces; None: all. Three fingers do not fit side by
    side on a 5 cm face without crossing, so the others only keep clear of the box and of the other fingers."""
    if not isinstance(box.asset, PrimitiveAsset) or box.asset.kind != "box":
        raise InputError("design_top_grasp needs a box object; pick a scene object whose asset is a box")
    torch.manual_seed(seed)
    dt = torch.float64
    half = torch.tensor(box.asset.size, dtype=dt) * box.scale
    R_box = quat_to_matrix(box.quat_wxyz)
    if abs(R_box[2, 2]) < 0.99:
        raise InputError("design_top_grasp needs an upright box (local z vertical); rotate it about z only")
    hm = HandModel(hand, dtype=dt)
    pts = sample_hand_point_sets(hm)
    polys = link_polytopes(hm)
    active = list(range(len(hm.spec.fingertips)) if fingers is None else fingers)
    probe_points = torch.cat([pts.surface_points, polys.points])
    probe_link = torch.cat([pts.surface_link, polys.point_link])
    T_table_box = np.eye(4)
    T_table_box[:3, :3], T_table_box[:3, 3] = R_box, box.position
    Tb = torch.tensor(T_table_box, dtype=dt)
    grip_z = half[2] - depth
    t = torch.tensor([0.0, 0.0, float(half[2]) + 0.04], dtype=dt, requires_grad=True)  # palm in the box frame
    q = hm.default_q().clone().requires_grad_(True)
    opt = torch.optim.Adam([t, q], lr=3e-3)
    table_z = -float(box.position[2])  # the table plane in the box frame (upright box)
    for it in range(iters):
        Tp = torch.eye(4, dtype=dt)
        Tp[:3, 3] = t
        poses = hm.forward_kinematics(q, hm.root_from_palm(Tp[None]))
        tips, normals = hm.fingertips(poses)
        tips, normals = tips[:, active], normals[:, active]
        face_x = torch.tensor([-1.0 if k == 0 else 1.0 for k in active], dtype=dt) * half[0]
        e_face = ((tips[0, :, 0] - face_x) ** 2).sum()
        e_z = ((tips[0, :, 2] - grip_z) ** 2).sum()
        e_y = (tips[0, :, 1].abs() - (half[1] - 0.003)).clamp_min(0).pow(2).sum()
        want = torch.zeros_like(normals[0])
        want[:, 0] = -torch.sign(face_x)
        e_n = (1 - (normals[0] * want).sum(-1)).sum()
        p = transform_link_points(poses, probe_points, probe_link)[0]
        e_pen = (0.0002 - _box_sdf(p, half)).clamp_min(0).pow(2).sum()  # 0.2 mm clear of the box
        e_pen = e_pen + (table_z + 0.005 - p[:, 2]).clamp_min(0).pow(2).sum()
        # links of different fingers 1 mm apart, ramped in over the first third: once two fingers cross like an X
        # no later push undoes it, so the fingers must never cross
        w_self = self_weight * min(1.0, 3.0 * it / iters)  # ramped in over the first third
        e_self = self_penetration_energy_exact(poses, polys, margin_m=0.001).sum()
        e_lim = ((hm.q_lower - q).clamp_min(0) + (q - hm.q_upper).clamp_min(0)).pow(2).sum()
        loss = 100 * e_face + 100 * e_z + 100 * e_y + 0.01 * e_n + 1e4 * e_pen + w_self * e_self + 10 * e_lim
        opt.zero_grad()
        loss.backward()
        opt.step()
        if verbose and (it % 300 == 0 or it == iters - 1):
            print(
                f"it {it}: face {e_face.item():.2e} z {e_z.item():.2e} normal {e_n.item():.3f} pen {e_pen.item():.2e} "
                f"self {e_self.item():.2e}"
            )
    with torch.no_grad():
        Tp = torch.eye(4, dtype=dt)
        Tp[:3, 3] = t
        T_root = (Tb @ hm.root_from_palm(Tp[None])[0]).numpy()
        qq = q.clamp(hm.q_lower, hm.q_upper)[0].numpy()
    return GraspSet(hand, hm.spec.joint_names, T_root[None], qq[None], np.ones(1), [box.name])
