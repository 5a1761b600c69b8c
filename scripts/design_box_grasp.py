"""Design the bundled example grasp: a LEAP top grasp of the 5 x 5 x 10 cm box in examples/box_scene.json.

A small, explicit optimization (not the synthesis pipeline): the palm faces down above the box,
the index/middle/ring pads are pulled onto the box's +x face and the thumb pad onto its -x face,
pads facing the faces, while hand surface points are pushed out of the box and above the table.
Writes the bundled grasp file of the hand. Run: python scripts/design_box_grasp.py [leap|allegro]
"""

import sys
from pathlib import Path

import numpy as np
import torch

from cadgrasp.formats import load_scene, save_grasps
from cadgrasp.kinematics import HandModel, sample_hand_point_sets, transform_link_points
from cadgrasp.structures import GraspSet

ROOT = Path(__file__).resolve().parents[1]
GRIP_DEPTH = {"leap": 0.02, "allegro": 0.03}
"""How far below the box top the pads go [m] (chosen for robustness to +-5 mm / +-5 deg perturbations)."""


def box_sdf(p: torch.Tensor, half: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    q = (p - centre).abs() - half
    return q.clamp_min(0).norm(dim=-1) + q.max(dim=-1).values.clamp_max(0)


def main(hand: str = "leap", depth: float | None = None) -> None:
    from cadgrasp.examples import BOX_GRASPS

    out = BOX_GRASPS[hand]
    torch.manual_seed(0)
    scene = load_scene(ROOT / "src" / "cadgrasp" / "examples" / "box_scene.json")
    box = scene.objects[0]
    half = torch.tensor(box.asset.size, dtype=torch.float64)
    centre = torch.tensor(box.position, dtype=torch.float64)
    hm = HandModel(hand, dtype=torch.float64)
    pts = sample_hand_point_sets(hm)
    depth = GRIP_DEPTH[hand] if depth is None else depth
    grip_z = centre[2] + half[2] - depth  # pads this far below the top face
    # palm frame = table frame rotation (palm -z points down, fingers along +x)
    T_palm = torch.eye(4, dtype=torch.float64)
    t = torch.tensor([0.0, 0.0, float(centre[2] + half[2]) + 0.04], dtype=torch.float64, requires_grad=True)
    q = hm.default_q().clone().requires_grad_(True)
    opt = torch.optim.Adam([t, q], lr=3e-3)
    for it in range(1500):
        Tp = T_palm.clone()
        Tp[:3, 3] = t
        T_root = hm.root_from_palm(Tp[None])
        poses = hm.forward_kinematics(q, T_root)
        tips, normals = hm.fingertips(poses)  # (1, F, 3), thumb first
        face_x = torch.tensor([-1.0] + [1.0] * (tips.shape[1] - 1), dtype=torch.float64) * half[0]
        e_face = ((tips[0, :, 0] - face_x) ** 2).sum()
        e_z = ((tips[0, :, 2] - grip_z) ** 2).sum()
        e_y = (tips[0, :, 1].abs() - (half[1] - 0.005)).clamp_min(0).pow(2).sum()
        # pad normals point into the face: fingers -x, thumb +x
        want = torch.zeros_like(normals[0])
        want[:, 0] = -torch.sign(face_x)
        e_n = (1 - (normals[0] * want).sum(-1)).sum()
        p = transform_link_points(poses, pts.surface_points, pts.surface_link)[0]
        e_pen = (-box_sdf(p, half, centre)).clamp_min(0).pow(2).sum() + (-p[:, 2] + 0.005).clamp_min(0).pow(2).sum()
        e_lim = ((hm.q_lower - q).clamp_min(0) + (q - hm.q_upper).clamp_min(0)).pow(2).sum()
        loss = 100 * e_face + 100 * e_z + 100 * e_y + 0.01 * e_n + 1e4 * e_pen + 10 * e_lim
        opt.zero_grad()
        loss.backward()
        opt.step()
        if it % 300 == 0 or it == 1499:
            print(
                f"it {it}: face {e_face.item():.2e} z {e_z.item():.2e} normal {e_n.item():.3f} pen {e_pen.item():.2e}",
                file=sys.stderr,
            )
    with torch.no_grad():
        Tp = T_palm.clone()
        Tp[:3, 3] = t
        T_root = hm.root_from_palm(Tp[None])[0].numpy()
        qq = q.clamp(hm.q_lower, hm.q_upper)[0].numpy()
    g = GraspSet(hand, hm.spec.joint_names, T_root[None], qq[None], np.ones(1), ["box"])
    save_grasps(g, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:2], *(float(a) for a in sys.argv[2:3]))
