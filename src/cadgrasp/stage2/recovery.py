"""Recovering a known grasp: IBS inputs that determine it, and how far a result lies from it.

A *labelled* IBS (``cadgrasp.ibs.IBSLabeler``) constrains a successful grasp, not the one it was labelled
from: the contact voxels lie between hand and object, only palmar points are attracted to them, and the
patches do not say which finger touches where, so with the official energies the original grasp is not
the energy's minimum (measured in ``docs/optimize.md``). To test the optimizer itself (does it find a known
minimum from the official initialization 0.2 m back?) ``determined_inputs`` builds the IBS a grasp would
have if the surface hugged the hand: the hand's collision surface pushed out by ``offset_m`` with normals
towards the hand, and the optimizer's own palmar points at the grasp as the contact sets. The energy's
minimum is then the grasp, up to sampling, and ``recovery_errors`` says how close the optimizer gets.
"""

from dataclasses import dataclass

import numpy as np
import torch

from cadgrasp.errors import CadGraspError
from cadgrasp.geometry import invert_transform
from cadgrasp.ibs.frame import ibs_frame
from cadgrasp.kinematics.hand_model import HandModel, rotate_link_vectors, transform_link_points
from cadgrasp.stage2.inputs import IBSInputs
from cadgrasp.stage2.optimizer import IBSGraspOptimizer
from cadgrasp.structures import GraspSet


def determined_inputs(
    optimizer: IBSGraspOptimizer,
    grasps: GraspSet,
    T_table_ibs: np.ndarray | None = None,
    offset_m: float = 0.003,
    n_surface: int = 4096,
    n_other: int = 80,
    n_thumb: int = 20,
    seed: int = 0,
) -> IBSInputs:
    """Stage-2 inputs whose energy minimum is ``grasps`` (G grasps of the optimizer's hand).

    ``T_table_ibs`` (G, 4, 4) defaults to the grasps' IBS frames (``point`` and palm rotation). Surface
    points closer than ``0.9 * offset_m`` to another part of the hand (where fingers touch each other or
    the palm) are dropped, so the hand at the grasp has no point on the wrong side of the surface.
    ``n_surface`` is 4x the official 1,024: with 1,024 the nearest surface point of a hand point is often
    one of another face, which leaves a penetration energy of 0.54 at the LEAP box grasp (0.18 with 4,096).
    """
    from scipy.spatial import cKDTree

    if grasps.hand != optimizer.spec.name:
        raise CadGraspError(f"grasps are for hand {grasps.hand!r}, the optimizer for {optimizer.spec.name!r}")
    if T_table_ibs is None:
        if grasps.point is None:
            raise CadGraspError("grasps have no `point`; pass T_table_ibs explicitly")
        T_table_ibs = ibs_frame(grasps.T_table_wrist, grasps.point, optimizer.spec)
    T_table_ibs = np.asarray(T_table_ibs, dtype=np.float64).reshape(len(grasps), 4, 4)
    hand, ps = optimizer.hand, optimizer.point_sets
    T_ibs_wrist = np.stack([invert_transform(T) for T in T_table_ibs]) @ grasps.T_table_wrist
    f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=hand.device)  # noqa: E731
    with torch.no_grad():
        poses = hand.forward_kinematics(f32(grasps.q), f32(T_ibs_wrist))
        surf = transform_link_points(poses, ps.surface_points, ps.surface_link).cpu().numpy()
        nrm = rotate_link_vectors(poses, ps.surface_normals, ps.surface_link).cpu().numpy()
        other = transform_link_points(poses, optimizer.finger_pts, optimizer.finger_link).cpu().numpy()
        thumb = transform_link_points(poses, optimizer.thumb_pts, optimizer.thumb_link).cpu().numpy()
    rng = np.random.default_rng(seed)
    S, N, O, T = [], [], [], []
    for i in range(len(grasps)):
        shell = surf[i] + offset_m * nrm[i]
        keep = cKDTree(surf[i]).query(shell)[0] > 0.9 * offset_m
        shell, inward = shell[keep], -nrm[i][keep]
        pick = rng.integers(len(shell), size=n_surface)
        S.append(shell[pick])
        N.append(inward[pick])
        O.append(other[i][rng.integers(len(other[i]), size=n_other)])
        T.append(thumb[i][rng.integers(len(thumb[i]), size=n_thumb)])
    return IBSInputs(f32(np.stack(S)), f32(np.stack(N)), f32(np.stack(O)), f32(np.stack(T)), T_table_ibs)


@dataclass
class RecoveryErrors:
    """How far G result grasps lie from G reference grasps of the same hand."""

    wrist_m: np.ndarray
    """(G,) wrist (root) translation error [m]."""
    wrist_deg: np.ndarray
    """(G,) wrist rotation error [deg]."""
    fingertip_m: np.ndarray
    """(G, F) distance between the fingertip pad points [m], thumb first."""

    def summary(self) -> dict:
        return {
            "wrist_cm_median": float(np.median(self.wrist_m) * 100),
            "wrist_deg_median": float(np.median(self.wrist_deg)),
            "fingertip_mm_median": float(np.median(self.fingertip_m) * 1000),
            "fraction_wrist_within_1cm": float(np.mean(self.wrist_m < 0.01)),
            "fraction_all_fingertips_within_5mm": float(np.mean(self.fingertip_m.max(1) < 0.005)),
        }


def recovery_errors(reference: GraspSet, result: GraspSet) -> RecoveryErrors:
    if reference.hand != result.hand or len(reference) != len(result):
        raise CadGraspError("recovery errors need the same hand and the same number of grasps")
    dT = np.stack([invert_transform(a) @ b for a, b in zip(reference.T_table_wrist, result.T_table_wrist)])
    cos = np.clip((np.trace(dT[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)
    hand = HandModel(reference.hand, dtype=torch.float64)

    def tips(g: GraspSet) -> np.ndarray:
        poses = hand.forward_kinematics(torch.as_tensor(g.q), torch.as_tensor(g.T_table_wrist))
        return hand.fingertips(poses)[0].numpy()

    return RecoveryErrors(
        np.linalg.norm(dT[:, :3, 3], axis=1),
        np.degrees(np.arccos(cos)),
        np.linalg.norm(tips(reference) - tips(result), axis=-1),
    )
