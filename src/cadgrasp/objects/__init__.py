"""Object sets for scene generation: embedded primitives, pybullet's random_urdfs, procedural household objects,
user mesh folders."""

from cadgrasp.objects.base import SPLITS, ObjectSet, split_of
from cadgrasp.objects.parts import mesh_parts
from cadgrasp.objects.registry import BUILTIN_SETS, get_object_set, resolve_mesh_asset

__all__ = ["BUILTIN_SETS", "SPLITS", "ObjectSet", "get_object_set", "mesh_parts", "resolve_mesh_asset", "split_of"]
