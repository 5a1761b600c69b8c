"""``scene.json``: a table and objects in the table frame (format ``cadgrasp.scene`` v1).

See ``docs/formats.md``. Lengths are metres; a value that looks like millimetres is
rejected with a hint.
"""

from pathlib import Path

import numpy as np

from cadgrasp.errors import FormatError
from cadgrasp.formats._io import (
    atomic_write_json,
    check_format,
    finite_array,
    finite_float,
    read_json,
    reading,
    require,
)
from cadgrasp.structures import BUILTIN_OBJECT_SETS, PRIMITIVE_KINDS, MeshAsset, PrimitiveAsset, Scene, SceneObject
from cadgrasp.units import MAX_GRASP_TRANSLATION_M, MAX_OBJECT_SIZE_M, millimetres_message

FORMAT = "cadgrasp.scene"
VERSION = 1
_SIZE_LEN = {"box": 3, "ellipsoid": 3, "cylinder": 2, "capsule": 2, "sphere": 1}
MAX_EXTENT_M = MAX_OBJECT_SIZE_M


def _mm_hint(where: str, value: object) -> str:
    return millimetres_message(where, str(value), "cadgrasp lengths are metres (e.g. 30 mm -> 0.03)")


def _asset_from_dict(a: dict, where: str, base: Path | None) -> PrimitiveAsset | MeshAsset:
    if not isinstance(a, dict):
        raise FormatError(f"{where}: must be an object with a 'type'")
    kind = require(a, "type", where)
    if kind == "mesh":
        if "set" in a:
            return _set_asset(a, where)
        files = require(a, "files", where)
        if isinstance(files, str):
            files = [files]
        if not files or not all(isinstance(f, str) for f in files):
            raise FormatError(f"{where}.files: expected a non-empty list of mesh file paths")
        resolved = []
        for f in files:
            p = Path(f)
            if not p.is_absolute() and base is not None:
                p = base / p
            if not p.is_file():
                raise FormatError(f"{where}.files: mesh file {p} does not exist (paths are relative to the scene file)")
            resolved.append(str(p.resolve()))
        max_parts = a.get("max_parts")
        return MeshAsset(
            tuple(resolved),
            a.get("id"),
            split_groups=bool(a.get("split_groups", False)),
            max_parts=None if max_parts is None else int(max_parts),
            base_scale=finite_float(a.get("base_scale", 1.0), f"{where}.base_scale", 1e-6, 1e3),
        )
    if kind not in PRIMITIVE_KINDS:
        raise FormatError(f"{where}.type: unknown asset type {kind!r}; use one of {list(PRIMITIVE_KINDS)} or 'mesh'")
    n = _SIZE_LEN[kind]
    size = finite_array(require(a, "size", where), (n,), f"{where}.size ({kind} takes {n} numbers)")
    if np.any(size <= 0):
        raise FormatError(f"{where}.size: sizes must be positive, got {size.tolist()}")
    if np.any(size > MAX_EXTENT_M):
        raise FormatError(_mm_hint(f"{where}.size", size.tolist()))
    return PrimitiveAsset(kind, tuple(float(s) for s in size))


USER_SET = "user"
"""Set kind of the user's own meshes: stored by object id and content hash, found in the prepared-object cache."""


def _set_asset(a: dict, where: str) -> MeshAsset:
    """A mesh of an object set, stored by id so scene files do not depend on cache paths (they can be moved
    and shared). It is resolved only when a model is built (:func:`cadgrasp.objects.resolve_mesh_asset`):
    loading a scene never downloads or prepares anything. A user mesh also stores its content hash."""
    name, oid = a["set"], str(require(a, "id", where))
    max_parts = a.get("max_parts")
    max_parts = None if max_parts is None else int(max_parts)
    if name == USER_SET:
        sha = require(a, "sha256", where)
        if not isinstance(sha, str) or len(sha) != 64 or any(c not in "0123456789abcdef" for c in sha):
            raise FormatError(f"{where}.sha256: expected the 64 hex digits of the mesh file's sha256, got {sha!r}")
        return MeshAsset(
            (),
            f"{USER_SET}/{oid}",
            split_groups=True,
            max_parts=max_parts,
            base_scale=finite_float(a.get("base_scale", 1.0), f"{where}.base_scale", 1e-6, 1e3),
            sha256=sha,
        )
    if name not in BUILTIN_OBJECT_SETS:
        raise FormatError(
            f"{where}.set: unknown object set {name!r}; use a built-in set {list(BUILTIN_OBJECT_SETS)} or "
            f"{USER_SET!r} (with 'sha256')"
        )
    return MeshAsset((), f"{name}/{oid}", max_parts=max_parts)


def _asset_to_dict(asset: PrimitiveAsset | MeshAsset, base: Path | None) -> dict:
    if isinstance(asset, PrimitiveAsset):
        return {"type": asset.kind, "size": list(asset.size)}
    if asset.sha256 is not None and asset.asset_id:
        ref: dict = {"type": "mesh", "set": USER_SET, "id": asset.asset_id.split("/", 1)[-1], "sha256": asset.sha256}
        if asset.max_parts is not None:
            ref["max_parts"] = asset.max_parts
        if asset.base_scale != 1.0:
            ref["base_scale"] = asset.base_scale
        return ref
    if asset.asset_id and asset.asset_id.split("/")[0] in BUILTIN_OBJECT_SETS:
        set_name, oid = asset.asset_id.split("/", 1)
        out_ref: dict = {"type": "mesh", "set": set_name, "id": oid}
        if asset.max_parts is not None:
            out_ref["max_parts"] = asset.max_parts
        return out_ref
    files = []
    for f in asset.files:
        p = Path(f)
        if base is not None:
            try:
                p = p.relative_to(base.resolve())
            except ValueError:
                pass
        files.append(str(p))
    out: dict = {"type": "mesh", "files": files}
    if asset.asset_id:
        out["id"] = asset.asset_id
    if asset.split_groups:
        out["split_groups"] = True
    if asset.max_parts is not None:
        out["max_parts"] = asset.max_parts
    if asset.base_scale != 1.0:
        out["base_scale"] = asset.base_scale
    return out


def scene_from_dict(obj: dict, base: Path | None = None, where: str = "scene") -> Scene:
    """Validate and convert a scene dict; ``base`` resolves relative mesh paths."""
    check_format(obj, FORMAT, (VERSION,), where)
    table = obj.get("table", {"type": "plane", "z": 0.0})
    if not isinstance(table, dict):
        raise FormatError(f"{where}.table: expected an object like {{'type': 'plane', 'z': 0.0}}")
    if table.get("type", "plane") != "plane":
        raise FormatError(f"{where}.table.type: only 'plane' is supported")
    if finite_float(table.get("z", 0.0), f"{where}.table.z") != 0.0:
        raise FormatError(f"{where}.table.z: the table top is the plane z = 0 by convention; move the objects instead")
    table_friction = finite_float(table.get("friction", 1.0), f"{where}.table.friction", 0.0, 10.0)
    raw = require(obj, "objects", where)
    if not isinstance(raw, list):
        raise FormatError(f"{where}.objects: expected a list")
    objects, names = [], set()
    for i, o in enumerate(raw):
        w = f"{where}.objects[{i}]"
        if not isinstance(o, dict):
            raise FormatError(f"{w}: expected an object")
        name = str(o.get("name", f"object_{i}"))
        if name in names:
            raise FormatError(f"{w}.name: duplicate object name {name!r}")
        names.add(name)
        w = f"{where}.objects[{i}] ({name!r})"
        asset = _asset_from_dict(require(o, "asset", w), f"{w}.asset", base)
        pose = require(o, "pose", w)
        if not isinstance(pose, dict):
            raise FormatError(f"{w}.pose: expected an object with 'position' and 'quat_wxyz'")
        pos = finite_array(require(pose, "position", f"{w}.pose"), (3,), f"{w}.pose.position")
        if np.any(np.abs(pos[:2]) > MAX_GRASP_TRANSLATION_M) or not -0.5 <= pos[2] <= MAX_GRASP_TRANSLATION_M:
            raise FormatError(_mm_hint(f"{w}.pose.position", pos.tolist()))
        quat = finite_array(require(pose, "quat_wxyz", f"{w}.pose"), (4,), f"{w}.pose.quat_wxyz")
        if abs(np.linalg.norm(quat) - 1.0) > 1e-3:
            raise FormatError(
                f"{w}.pose.quat_wxyz: not a unit quaternion (norm {np.linalg.norm(quat):.4f}); normalize it"
            )
        scale = finite_float(o.get("scale", 1.0), f"{w}.scale", 1e-4, 100.0)
        mass = finite_float(o.get("mass", 0.1), f"{w}.mass", 1e-4, 100.0)
        friction = finite_float(o.get("friction", 1.0), f"{w}.friction", 0.0, 10.0)
        objects.append(SceneObject(name, asset, pos, quat / np.linalg.norm(quat), scale, mass, friction))
    meta = obj.get("meta", {})
    if not isinstance(meta, dict):
        raise FormatError(f"{where}.meta: expected an object, got {type(meta).__name__}")
    return Scene(objects, table_friction, str(obj.get("name", "scene")), dict(meta))


def scene_to_dict(scene: Scene, base: Path | None = None) -> dict:
    return {
        "format": FORMAT,
        "version": VERSION,
        "name": scene.name,
        "units": "m",
        "table": {"type": "plane", "z": 0.0, "friction": scene.table_friction},
        "objects": [
            {
                "name": o.name,
                "asset": _asset_to_dict(o.asset, base),
                "scale": o.scale,
                "mass": o.mass,
                "friction": o.friction,
                "pose": {"position": np.asarray(o.position).tolist(), "quat_wxyz": np.asarray(o.quat_wxyz).tolist()},
            }
            for o in scene.objects
        ],
        "meta": scene.meta,
    }


def load_scene(path: str | Path) -> Scene:
    path = Path(path)
    obj = read_json(path, "scene")
    with reading(path, "fix the file against docs/formats.md (cadgrasp.scene v1) or regenerate it"):
        return scene_from_dict(obj, base=path.parent.resolve(), where=str(path))


def save_scene(scene: Scene, path: str | Path) -> None:
    path = Path(path)
    atomic_write_json(path, scene_to_dict(scene, base=path.parent.resolve()))
