"""The grasp point: the object surface point best aligned with the palm-to-fingertips axis.

DexGraspNet 2.0's rule (official section 3), hand-agnostic: c = the palm centre (origin of the palm
frame), m = the midpoint of the thumb tip and the mean of the other fingertips (the official code uses
the middle finger), axis a = unit(m - c). For object surface points x: height h = (x - c) . a, angle
alpha = arccos(|h| / |x - c|). Admissible: h > 0, alpha < 30 deg, h - h_min < 2 cm. The point maximizing
w = exp(-ln2 alpha / 10 deg - ln2 (h - h_min) / 1.5 cm) is the grasp point. Without an admissible point,
the object point nearest to the ray c + t a (t > 0) is used.
"""

import numpy as np
import torch

from cadgrasp.kinematics.hand_model import HandModel


def palm_axis(hand: HandModel, T_table_wrist: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Palm centres c (N, 3) and unit palm-to-fingertips axes (N, 3), table frame."""
    with torch.no_grad():
        Tt = torch.as_tensor(T_table_wrist, dtype=hand.dtype, device=hand.device)
        poses = hand.forward_kinematics(torch.as_tensor(q, dtype=hand.dtype, device=hand.device), Tt)
        tips, _ = hand.fingertips(poses)
        c = hand.palm_pose(Tt)[:, :3, 3]
        m = 0.5 * (tips[:, 0] + tips[:, 1:].mean(1))
        a = m - c
    a = a / a.norm(dim=-1, keepdim=True)
    return c.double().cpu().numpy(), a.double().cpu().numpy()


def grasp_point_from_surface(c: np.ndarray, axis: np.ndarray, surface: np.ndarray) -> np.ndarray:
    """The grasp point for one palm centre c (3,), axis (3,) and object surface samples (P, 3)."""
    v = surface - c
    h = v @ axis
    r = np.linalg.norm(v, axis=1) + 1e-12
    alpha = np.degrees(np.arccos(np.clip(np.abs(h) / r, 0, 1)))
    ok = (h > 0) & (alpha < 30)
    if ok.any():
        h_min = h[ok].min()
        ok &= h - h_min < 0.02
        w = np.where(ok, np.exp(-np.log(2) * alpha / 10 - np.log(2) * (h - h_min) / 0.015), -np.inf)
        return surface[int(np.argmax(w))]
    t = np.clip(h, 0, None)
    return surface[int(np.argmin(np.linalg.norm(v - t[:, None] * axis, axis=1)))]
