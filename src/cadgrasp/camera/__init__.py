"""Real-camera inputs of ``cadgrasp predict``: camera JSON, depth / cloud / mask / colour files, the table plane,
and the ``Observation`` built from them (frames and rules in :mod:`cadgrasp.camera.observe`)."""

from cadgrasp.camera.io import load_cloud, load_color, load_depth, load_mask
from cadgrasp.camera.observe import CameraInput, WorkspaceConfig, observation_from_cloud, observation_from_depth
from cadgrasp.camera.plane import PlaneFitConfig, TablePlane, fit_table_plane, given_table_plane
from cadgrasp.camera.ply import read_ply_points, write_ply_points
from cadgrasp.camera.spec import CameraSpec, load_camera_json, save_camera_json

__all__ = [
    "CameraInput",
    "CameraSpec",
    "PlaneFitConfig",
    "TablePlane",
    "WorkspaceConfig",
    "fit_table_plane",
    "given_table_plane",
    "load_camera_json",
    "load_cloud",
    "load_color",
    "load_depth",
    "load_mask",
    "observation_from_cloud",
    "observation_from_depth",
    "read_ply_points",
    "save_camera_json",
    "write_ply_points",
]
