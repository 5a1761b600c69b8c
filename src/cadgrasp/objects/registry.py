"""Object-set lookup by name (built-in sets) or folder (the user's meshes), and resolution of set references."""

import dataclasses
from pathlib import Path

from cadgrasp.errors import CadGraspError, FormatError, UnknownNameError
from cadgrasp.objects.base import ObjectSet
from cadgrasp.objects.household import HouseholdSet
from cadgrasp.objects.primitives import PrimitiveSet
from cadgrasp.objects.random_urdfs import RandomUrdfSet
from cadgrasp.objects.user_meshes import PrepareConfig, UserMeshSet, prepared_asset
from cadgrasp.structures import BUILTIN_OBJECT_SETS, MeshAsset

BUILTIN_SETS = BUILTIN_OBJECT_SETS


def get_object_set(spec: str, unit_scale: float | None = None) -> ObjectSet:
    """``primitives``, ``random_urdfs``, ``household`` or a folder of meshes (``unit_scale``: its file units in
    metres, e.g. 0.01 for centimetres; None: metres, a file that looks otherwise is refused with its factor)."""
    if unit_scale is not None and not Path(spec).expanduser().is_dir():
        raise CadGraspError(
            f"--unit-scale {unit_scale}: only a folder of meshes has file units; {spec!r} is a built-in set"
        )
    if spec == "primitives":
        return PrimitiveSet()
    if spec == "random_urdfs":
        return RandomUrdfSet()
    if spec == "household":
        return HouseholdSet()
    if Path(spec).expanduser().is_dir():
        return UserMeshSet(spec, PrepareConfig(unit_scale=unit_scale))
    raise UnknownNameError("object set", spec, list(BUILTIN_SETS) + ["<folder of .obj/.stl/.ply/.glb meshes>"])


def resolve_mesh_asset(asset: MeshAsset) -> MeshAsset:
    """The asset with its mesh files: a reference by set and id (as scene files store built-in set objects)
    is looked up in its set here, when a model is built, so that loading a scene file never fetches assets; a user
    mesh (stored by content hash) is found among the prepared objects of the cache."""
    if asset.files:
        return asset
    if asset.sha256 is not None:
        return prepared_asset(asset)
    if not asset.asset_id or "/" not in asset.asset_id:
        raise FormatError(f"mesh asset {asset} has neither files nor a '<set>/<id>' reference")
    set_name, oid = asset.asset_id.split("/", 1)
    if set_name not in BUILTIN_SETS:
        raise FormatError(
            f"mesh asset {asset.asset_id!r}: unknown object set {set_name!r}; built-in sets: {list(BUILTIN_SETS)}"
        )
    found = get_object_set(set_name).asset(oid)
    if not isinstance(found, MeshAsset):
        raise FormatError(f"mesh asset {asset.asset_id!r}: object set {set_name!r} does not hold meshes")
    if asset.max_parts is not None:
        found = dataclasses.replace(found, max_parts=asset.max_parts)
    return found
