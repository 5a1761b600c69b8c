"""The 1,000 procedurally generated objects of ``pybullet_data/random_urdfs`` (zlib licence).

Fetched from the pinned ``pybullet==3.2.7`` wheel into ``$CADGRASP_HOME/objects/random_urdfs``.
Each ``NNN/NNN.obj`` is already split into convex parts (``o convex_K`` groups); each part becomes
its own MuJoCo mesh geom (one hull of the whole object would be up to 15x too large). Objects keep
at most ``max_parts`` parts (the largest by volume; 69 objects have more than 16), use the URDF's
mesh scale (0.015 for all), and get their inertia from uniform density (the URDF inertias are
placeholders). Excluded: object 168 (NaN vertices) and objects whose longest side is under 3 cm or
shortest under 5 mm at that scale (too small or flat to grasp); see ``index.json`` in the cache.
"""

import json
import re
from pathlib import Path

import numpy as np

from cadgrasp.assets import ensure_asset
from cadgrasp.errors import FormatError, UnknownNameError
from cadgrasp.formats._io import atomic_write_json
from cadgrasp.formats.meshes import read_obj_groups
from cadgrasp.objects.base import ObjectSet
from cadgrasp.structures import MeshAsset

ASSET = "objects/random_urdfs"
INDEX_VERSION = 1
MIN_LONGEST_M = 0.03
MIN_SHORTEST_M = 0.005
_SCALE_RE = re.compile(r'<mesh\s+filename="[^"]+"\s+scale="([\d.eE+-]+)\s+([\d.eE+-]+)\s+([\d.eE+-]+)"')


def _reason(exc: FormatError) -> str:
    """Why an unreadable mesh is left out, in the index's short words."""
    return "NaN vertices" if "NaN" in str(exc) else f"unreadable mesh: {exc}"


def _build_index(root: Path) -> dict:
    entries = {}
    for d in sorted(p for p in root.iterdir() if p.is_dir() and p.name.isdigit()):
        oid = d.name
        obj, urdf = d / f"{oid}.obj", d / f"{oid}.urdf"
        m = _SCALE_RE.search(urdf.read_text()) if urdf.is_file() else None
        scale = float(m.group(1)) if m else 1.0
        try:
            groups = read_obj_groups(obj)
        except FormatError as exc:
            # object 168's vertices are NaN: the reader refuses it, and the set leaves it out instead of failing
            entries[oid] = {"parts": 0, "scale": scale, "extent_m": [0.0, 0.0, 0.0], "excluded": _reason(exc)}
            continue
        V = np.concatenate([g[1][0] for g in groups])
        ext = ((V.max(0) - V.min(0)) * scale).tolist()
        reason = None
        if max(ext) < MIN_LONGEST_M:
            reason = f"longest side {max(ext) * 100:.1f} cm < 3 cm"
        elif min(ext) < MIN_SHORTEST_M:
            reason = f"shortest side {min(ext) * 1000:.1f} mm < 5 mm"
        entries[oid] = {"parts": len(groups), "scale": scale, "extent_m": ext, "excluded": reason}
    return {"version": INDEX_VERSION, "objects": entries}


class RandomUrdfSet(ObjectSet):
    name = "random_urdfs"

    def __init__(self, max_parts: int = 16) -> None:
        self.max_parts = max_parts
        self.root = ensure_asset(ASSET)
        index_file = self.root / "index.json"
        index = None
        if index_file.is_file():
            try:
                index = json.loads(index_file.read_text())
            except json.JSONDecodeError:
                index = None
        if not index or index.get("version") != INDEX_VERSION:
            index = _build_index(self.root)
            atomic_write_json(index_file, index)
        self.index = index["objects"]

    def all_ids(self) -> list[str]:
        return sorted(k for k, v in self.index.items() if v["excluded"] is None)

    def excluded(self) -> dict[str, str]:
        return {k: v["excluded"] for k, v in self.index.items() if v["excluded"]}

    def asset(self, object_id: str) -> MeshAsset:
        entry = self.index.get(object_id)
        if entry is None:
            raise UnknownNameError("random_urdfs object id", object_id, ["000 ... 999"])
        if entry["excluded"]:
            raise UnknownNameError(
                f"usable random_urdfs object id ({object_id} excluded: {entry['excluded']})",
                object_id,
                ["see RandomUrdfSet().all_ids()"],
            )
        return MeshAsset(
            files=(str(self.root / object_id / f"{object_id}.obj"),),
            asset_id=f"{self.name}/{object_id}",
            split_groups=True,
            max_parts=self.max_parts,
            base_scale=entry["scale"],
        )
