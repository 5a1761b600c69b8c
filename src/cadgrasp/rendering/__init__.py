"""Single-view observations: camera model, depth rendering (GL / ray casting), point clouds, noise, I/O."""

from cadgrasp.rendering.camera import CameraIntrinsics, ViewSamplerConfig, look_at, sample_views
from cadgrasp.rendering.noise import DepthNoiseConfig, add_depth_noise
from cadgrasp.rendering.pointcloud import CloudConfig, backproject, view_to_observation
from cadgrasp.rendering.renderer import SceneRenderer

__all__ = [
    "CameraIntrinsics",
    "CloudConfig",
    "DepthNoiseConfig",
    "SceneRenderer",
    "ViewSamplerConfig",
    "add_depth_noise",
    "backproject",
    "look_at",
    "sample_views",
    "view_to_observation",
]
