"""Object sets for scene generation: embedded primitives, pybullet's random_urdfs, user mesh folders."""

from pathlib import Path

from cadgrasp.objects.base import SPLITS, ObjectSet, split_of
from cadgrasp.objects.parts import mesh_parts

BUILTIN_SETS = ("primitives", "random_urdfs")


def get_object_set(spec: str) -> ObjectSet:
    """``primitives``, ``random_urdfs`` or a folder of meshes."""
    if spec == "primitives":
        from cadgrasp.objects.primitives import PrimitiveSet

        return PrimitiveSet()
    if spec == "random_urdfs":
        from cadgrasp.objects.random_urdfs import RandomUrdfSet

        return RandomUrdfSet()
    if Path(spec).expanduser().is_dir():
        from cadgrasp.objects.user_meshes import UserMeshSet

        return UserMeshSet(spec)
    from cadgrasp.errors import UnknownNameError

    raise UnknownNameError("object set", spec, list(BUILTIN_SETS) + ["<folder of .obj/.stl/.ply meshes>"])


__all__ = ["BUILTIN_SETS", "SPLITS", "ObjectSet", "get_object_set", "mesh_parts", "split_of"]
