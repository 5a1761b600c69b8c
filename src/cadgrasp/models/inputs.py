"""What the learned models read, built alike by training's datasets and at inference.

The inference path (``stage1``, ``pipeline``, ``predict``) imports these from here, never from the training
stack: a robot that only predicts needs no dataset, job or simulator code.
"""

from typing import Any

import numpy as np
import torch

from cadgrasp.ibs.encoding import condition_grid
from cadgrasp.ibs.grid import IBSGrid
from cadgrasp.structures import Observation

SCENE_NET_POINTS = 20_000
"""View-cloud points per scene-network sample in training (``ViewCloudConfig.n_points``), when a model's record
names none."""
IBS_CONDITION_POINTS = 40_000
"""Cloud points voxelized into an IBS condition in training (``IBSGridConfig.n_points``, the official
single-view 40,000), when a model's record names none."""


def scene_net_inputs(
    obs: Observation, image_hw: tuple[int, int], R_aug: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """The scene network's inputs from a view cloud, as training builds them (and inference, with ``R_aug`` None):
    ``points`` (N, 3) float32 [m] in camera' (the camera frame turned by ``R_aug`` (3, 3); identity when None),
    ``pixel_index`` (N,) int64 (v W + u), ``image_hw`` (2,) int64 [px] and ``height`` (N,) float32 [m], the
    points' table-frame z (for a network with a height head). ``obs`` needs ``T_table_camera``."""
    points_camera = obs.points_camera.astype(np.float64)
    R = np.eye(3) if R_aug is None else R_aug
    return {
        "points": (points_camera @ R.T).astype(np.float32),
        "pixel_index": np.asarray(obs.pixel_index, dtype=np.int64),
        "image_hw": np.array(image_hw, dtype=np.int64),
        "height": np.asarray(obs.points_table, dtype=np.float64)[:, 2].astype(np.float32),
    }


def condition_grids(points_table: np.ndarray, T_table_ibs: np.ndarray, grid: IBSGrid) -> np.ndarray:
    """(M, 1, R, R, R) float32 condition grids of one cloud (N, 3) [m] (table frame) in M IBS frames
    ``T_table_ibs`` (M, 4, 4): the IBS model's input, built alike in training and at inference
    (:func:`cadgrasp.ibs.encoding.condition_grid` per frame)."""
    T = np.asarray(T_table_ibs, dtype=np.float64).reshape(-1, 4, 4)
    R = grid.resolution
    if not len(T):
        return np.zeros((0, 1, R, R, R), np.float32)
    return np.stack([condition_grid(points_table, t, grid) for t in T])


def frozen_scene_net(
    scene_weights: str | None, random_scene: Any = None, random_scene_seed: int = 0
) -> "torch.nn.Module":
    """The frozen scene network a wrist model was trained on (eval mode, no gradients): loaded from
    ``scene_weights`` (a model folder, or ``scene_net`` for the shipped weights), else randomly initialised from
    ``random_scene`` (a ``SceneNetConfig``) with torch seed ``random_scene_seed`` (tests and ``ci`` runs)."""
    from cadgrasp.models.scene_net import SceneNet

    if scene_weights is not None:
        net = SceneNet.from_pretrained(scene_weights)
    else:
        if random_scene is None:
            raise ValueError("frozen_scene_net needs scene_weights or random_scene")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(random_scene_seed)
            net = SceneNet(random_scene)
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return net
