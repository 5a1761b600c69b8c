"""Pictures of a prediction: the observed cloud, every returned hand and its predicted IBS (PNG and HTML).

The layers are those of ``cadgrasp.ibs.viz`` (scene, hand, IBS surface, other-finger and thumb contacts),
here in the table frame moved to the grasps' centre, so its two fixed PNG views and its offline HTML viewer
frame the whole workspace rather than one IBS cube. With a colour image of the view, the hands and contacts
are also drawn over it.
"""

from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

from cadgrasp.ibs.encoding import ibs_point_sets
from cadgrasp.ibs.viewer import GraspLayers, HandMesher, cloud_colours
from cadgrasp.ibs.viz import COLOURS
from cadgrasp.kinematics import HandModel, sample_hand_point_sets, transform_link_points
from cadgrasp.predict.prediction import Prediction

CROP_RADIUS_M = 0.18
"""Scene points farther than this (in x, y) from the grasps' centre are left out of the pictures [m]; it
keeps the workspace inside the PNG's fixed views."""


def hand_points_table(pred: Prediction, max_points: int = 1500) -> list[np.ndarray]:
    """Per grasp, points sampled on the hand's surface at the grasp [m], table frame ((P, 3) each)."""
    if not len(pred):
        return []
    hm = HandModel(pred.hand)
    ps = sample_hand_point_sets(hm)
    pts, link = ps.surface_points, ps.surface_link
    if len(pts) > max_points:
        keep = torch.as_tensor(np.random.default_rng(0).choice(len(pts), max_points, replace=False))
        pts, link = pts[keep], link[keep]
    with torch.no_grad():
        poses = hm.forward_kinematics(
            torch.as_tensor(pred.q, dtype=torch.float32), torch.as_tensor(pred.T_table_wrist, dtype=torch.float32)
        )
        h = transform_link_points(poses, pts, link).double().numpy()
    return list(h)


def viewer_layers(
    pred: Prediction, observation_points: np.ndarray, labels: np.ndarray | None = None, max_scene: int = 20000
) -> tuple[np.ndarray, np.ndarray, list[GraspLayers], np.ndarray]:
    """What the grasp viewer (``cadgrasp.ibs.viewer``) draws: the cloud near the grasps (moved by the centre, as
    the PNG and HTML always were) with its colours (per object with ``labels``, else by height), one ``GraspLayers`` per
    grasp (its hand's cover at the grasp, its own IBS sets; best first) and the centre [m, table frame]."""
    cloud = np.asarray(observation_points, np.float64).reshape(-1, 3)
    if len(pred):
        centre = pred.point.mean(axis=0)
    else:
        above = cloud[cloud[:, 2] > 0.005]
        centre = (above if len(above) else cloud).mean(axis=0)
    centre = centre * np.array([1.0, 1.0, 0.0])  # keep z = 0 at the table top
    keep = np.flatnonzero(np.linalg.norm(cloud[:, :2] - centre[:2], axis=1) < CROP_RADIUS_M)
    if len(keep) > max_scene:
        keep = np.sort(np.random.default_rng(0).choice(keep, max_scene, replace=False))
    colours = cloud_colours(cloud[keep], None if labels is None else np.asarray(labels)[keep])
    grasps = []
    if len(pred):
        mesher = HandMesher(pred.hand)
        gs = pred.grasp_set()
        for i in range(len(pred)):
            v, f = mesher.at(gs, i)
            sets = {k: p - centre for k, p in ibs_point_sets(pred.candidates[i].ibs, frame="table").items()}
            label = f"#{i + 1}: energy {pred.energy[i]:.3g}, Q {pred.fc_score[i]:.2f}"
            grasps.append(GraspLayers(label, v - centre, f, sets))
    return cloud[keep] - centre, colours, grasps, centre


def render_overlay(
    color: np.ndarray,
    K: np.ndarray,
    T_table_camera: np.ndarray,
    pred: Prediction,
    out: str | Path,
    title: str = "",
) -> Path:
    """The colour image (H, W, 3) uint8 with every hand (and its IBS contacts) projected through ``K``
    (3, 3) [px] from the camera at ``T_table_camera`` (4, 4); grasp ranks written at the grasp points."""
    img = Image.fromarray(np.asarray(color, np.uint8)).convert("RGB")
    draw = ImageDraw.Draw(img)
    T_camera_table = np.linalg.inv(T_table_camera)
    W, H = img.size

    def project(p_table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = p_table @ T_camera_table[:3, :3].T + T_camera_table[:3, 3]
        p = p[p[:, 2] > 1e-3]
        u = K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]
        v = K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]
        ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        return u[ok], v[ok]

    for i, h in enumerate(hand_points_table(pred)):
        u, v = project(h)
        for x, y in zip(u, v):
            draw.point((float(x), float(y)), fill=COLOURS["hand"])
        c = pred.candidates[i]
        for name, pts in ibs_point_sets(c.ibs, frame="table").items():
            if name == "surface":
                continue
            u, v = project(pts)
            for x, y in zip(u, v):
                draw.rectangle([x - 1, y - 1, x + 1, y + 1], fill=COLOURS[name])
        u, v = project(pred.point[i : i + 1])
        if len(u):
            draw.text((float(u[0]) + 4, float(v[0]) - 12), f"#{i}", fill=(255, 255, 0))
    if title:
        draw.text((6, 4), title, fill=(255, 255, 255))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    img.save(out)
    return out
