"""Convex parts of mesh assets, as MuJoCo will simulate them."""

import functools

import numpy as np

from cadgrasp.errors import FormatError
from cadgrasp.formats.meshes import Mesh, mesh_volume, read_mesh, read_obj_groups
from cadgrasp.objects.registry import resolve_mesh_asset
from cadgrasp.structures import MeshAsset


@functools.lru_cache(maxsize=256)
def _parts_cached(asset: MeshAsset) -> tuple[Mesh, ...]:
    asset = resolve_mesh_asset(asset)
    parts: list[Mesh] = []
    for f in asset.files:
        if asset.split_groups and f.lower().endswith(".obj"):
            parts.extend(m for _, m in read_obj_groups(f))
        else:
            parts.append(read_mesh(f))
    for V, _ in parts:
        if not np.all(np.isfinite(V)):
            raise FormatError(f"mesh {asset.asset_id or asset.files[0]} has NaN or infinite vertices")
    parts = [(V * asset.base_scale, F) for V, F in parts if len(F) >= 4]
    if not parts:
        raise FormatError(f"mesh {asset.asset_id or asset.files[0]} has no part with at least 4 faces")
    if asset.max_parts is not None and len(parts) > asset.max_parts:
        vols = [abs(mesh_volume(V, F)) for V, F in parts]
        keep = sorted(np.argsort(vols)[::-1][: asset.max_parts])
        parts = [parts[i] for i in keep]
    return tuple(parts)


def mesh_parts(asset: MeshAsset) -> list[Mesh]:
    """The asset's convex parts (vertices in metres at ``base_scale``, before the scene object's scale)."""
    return list(_parts_cached(asset))
