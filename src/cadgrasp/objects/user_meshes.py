"""User meshes: a folder of ``.obj`` / ``.stl`` / ``.ply`` files in metres, one object per file.

Each mesh is checked for units (a longest side over 1 m is taken for millimetres, under 1 cm for a
mistake) and for convexity: if its volume is under 95 % of its convex hull's, it is decomposed
into convex parts with CoACD (``pip install 'cadgrasp[meshes]'``). OBJ files already split into
groups can declare them convex with ``prepared=True``. Parts are cached next to the meshes in
``.cadgrasp_convex/<name>.obj`` (keyed by the source file's sha256), written atomically.
"""

import hashlib
import json
from pathlib import Path

import numpy as np

from cadgrasp.errors import CadGraspError, FormatError, UnknownNameError
from cadgrasp.formats.meshes import convex_hull_volume, mesh_volume, read_mesh, write_obj
from cadgrasp.objects.base import ObjectSet
from cadgrasp.structures import MeshAsset

SUFFIXES = (".obj", ".stl", ".ply")
CONVEX_RATIO = 0.95
MAX_LONGEST_M = 1.0
MIN_LONGEST_M = 0.01


def _run_coacd(V: np.ndarray, F: np.ndarray, threshold: float) -> list[tuple[np.ndarray, np.ndarray]]:
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(np.asarray(V, np.float64), np.asarray(F, np.int32)), threshold=threshold)
    return [(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)) for v, f in parts]


def _decompose(V: np.ndarray, F: np.ndarray, name: str, threshold: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """CoACD in a child process: it is native code that can crash on broken (non-manifold) meshes."""
    import importlib.util
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    if importlib.util.find_spec("coacd") is None:
        raise CadGraspError(
            f"mesh {name!r} is not convex and needs a convex decomposition: install it with "
            "`pip install 'cadgrasp[meshes]'` (CoACD), or split the mesh into convex OBJ groups yourself"
        )
    try:
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as ex:
            return ex.submit(_run_coacd, V, F, threshold).result()
    except BrokenProcessPool:
        raise CadGraspError(
            f"CoACD crashed while decomposing {name!r}; make sure the mesh is a closed, manifold surface"
        ) from None


class UserMeshSet(ObjectSet):
    def __init__(self, folder: str | Path, decompose_threshold: float = 0.05) -> None:
        self.folder = Path(folder).expanduser().resolve()
        if not self.folder.is_dir():
            raise CadGraspError(f"object folder {self.folder} does not exist")
        self.name = self.folder.name
        self.threshold = decompose_threshold
        self.files = {p.stem: p for p in sorted(self.folder.iterdir()) if p.suffix.lower() in SUFFIXES}
        if not self.files:
            raise CadGraspError(f"object folder {self.folder} has no {'/'.join(SUFFIXES)} meshes")

    def all_ids(self) -> list[str]:
        return sorted(self.files)

    def asset(self, object_id: str) -> MeshAsset:
        src = self.files.get(object_id)
        if src is None:
            raise UnknownNameError(f"mesh in {self.folder}", object_id, self.all_ids())
        digest = hashlib.sha256(src.read_bytes()).hexdigest()
        cache = self.folder / ".cadgrasp_convex"
        out, meta = cache / f"{object_id}.obj", cache / f"{object_id}.json"
        if not (out.is_file() and meta.is_file() and json.loads(meta.read_text()).get("sha256") == digest):
            self._prepare(src, out, meta, digest)
        return MeshAsset(files=(str(out),), asset_id=f"{self.name}/{object_id}", split_groups=True)

    def _prepare(self, src: Path, out: Path, meta: Path, digest: str) -> None:
        V, F = read_mesh(src)
        if not np.all(np.isfinite(V)):
            raise FormatError(f"{src}: mesh has NaN or infinite vertices")
        longest = float((V.max(0) - V.min(0)).max())
        if longest > MAX_LONGEST_M:
            raise FormatError(
                f"{src}: longest side {longest:.3g} looks like millimetres; meshes must be in metres "
                f"(scale the file by 0.001)"
            )
        if longest < MIN_LONGEST_M:
            raise FormatError(f"{src}: longest side {longest:.3g} m is under 1 cm; are the units right?")
        vol = abs(mesh_volume(V, F))
        hull = convex_hull_volume(V, F)
        ratio = vol / hull if hull > 0 else 0.0
        parts = [(V, F)] if ratio >= CONVEX_RATIO else _decompose(V, F, src.name, self.threshold)
        write_obj(out, parts)
        from cadgrasp.formats._io import atomic_write_json

        atomic_write_json(meta, {"source": src.name, "sha256": digest, "volume_ratio": ratio, "parts": len(parts)})
