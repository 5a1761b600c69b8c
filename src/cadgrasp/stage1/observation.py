"""What the learned stage 1 needs of an observation, checked before any model runs."""

import numpy as np

from cadgrasp.errors import InputError
from cadgrasp.structures import Observation

VIEW_FIX = (
    "build it from a depth view: cadgrasp.rendering.view_to_observation / cadgrasp.stage1.oracle_view for a "
    "rendered view, the cadgrasp.camera projection for a real camera or a point cloud"
)
"""How to make an observation the learned stage 1 reads, for its error messages."""


def check_observation(observation: Observation | None) -> Observation:
    """The observation if the learned stage 1's scene network can read it (points, camera pose, pixel indices), else
    an ``InputError`` naming what is missing and how to make it."""
    if not isinstance(observation, Observation):
        raise InputError(
            f"LearnedStage1 needs an Observation of one depth view, got {type(observation).__name__}; {VIEW_FIX}"
        )
    pts = np.asarray(observation.points_table)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise InputError(f"the observation has points of shape {pts.shape}; it needs (N, 3) [m] with N >= 1")
    if not np.isfinite(pts).all():
        bad = int((~np.isfinite(pts)).any(axis=1).sum())
        raise InputError(f"{bad} of {len(pts)} observation points are NaN or infinite; drop them (depth 0 = no point)")
    T = observation.T_table_camera
    if T is None or np.shape(T) != (4, 4) or not np.isfinite(T).all():
        raise InputError(
            "the learned stage 1 needs the camera pose (Observation.T_table_camera (4, 4)): the models read the "
            f"cloud in the camera frame; {VIEW_FIX}"
        )
    pix, hw = observation.pixel_index, observation.image_hw
    if pix is None or hw is None:
        what = "pixel_index (the flat pixel v W + u of each point)" if pix is None else "image_hw ((H, W) [px])"
        raise InputError(
            f"the observation has no {what}: the scene network is a range-image network and reads each point's "
            f"pixel in its depth view; set Observation.pixel_index and Observation.image_hw, or {VIEW_FIX}"
        )
    pix = np.asarray(pix)
    if pix.shape != (len(pts),) or not np.issubdtype(pix.dtype, np.integer):
        raise InputError(f"Observation.pixel_index must be (N,) = ({len(pts)},) integers, got {pix.shape} {pix.dtype}")
    if len(hw) != 2 or min(int(n) for n in hw) < 1 or pix.min() < 0 or pix.max() >= int(hw[0]) * int(hw[1]):
        raise InputError(
            f"Observation.pixel_index spans [{pix.min()}, {pix.max()}] but image_hw = {tuple(hw)}; pixel indices "
            "must lie in [0, H W) of the view they were taken from"
        )
    return observation
