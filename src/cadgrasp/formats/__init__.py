"""Versioned, validated file formats (documented in ``docs/formats.md``)."""

from cadgrasp.formats.grasps import load_grasps, save_grasps
from cadgrasp.formats.scene import load_scene, save_scene, scene_from_dict, scene_to_dict

__all__ = ["load_grasps", "load_scene", "save_grasps", "save_scene", "scene_from_dict", "scene_to_dict"]
