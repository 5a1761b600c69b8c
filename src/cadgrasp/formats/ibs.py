"""Per-scene IBS label files ``ibs/<scene>.npz`` (format ``cadgrasp.ibs`` v1), compact and atomic.

Arrays: ``resolution``, ``extent_m``; per IBS i (N of them): ``T_table_ibs`` (N, 4, 4), ``grasp_index`` (N,),
``target`` (N,) str; the voxel sets in CSR form: ``occupancy`` (concatenated uint32 flat indices) with
``occupancy_ptr`` (N + 1,), likewise ``other``/``other_ptr`` and ``thumb``/``thumb_ptr``; optionally
``visible`` (V, N) bool with ``views`` (V,) view file names: the grasp point is within 1 cm of that view's cloud.
"""

import io
from pathlib import Path

import numpy as np

from cadgrasp.errors import FormatError
from cadgrasp.formats._io import array_field, atomic_write_bytes, read_npz, reading, scalar
from cadgrasp.structures import SparseIBS

FORMAT = "cadgrasp.ibs"
VERSION = 1


def _csr(sets: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    ptr = np.zeros(len(sets) + 1, dtype=np.int64)
    ptr[1:] = np.cumsum([len(s) for s in sets])
    data = np.concatenate(sets).astype(np.uint32) if sets else np.zeros(0, np.uint32)
    return data, ptr


def save_ibs(
    path: str | Path, items: list[SparseIBS], visible: np.ndarray | None = None, views: list[str] | None = None
) -> None:
    if not items:
        raise FormatError("no IBS to save")
    res = {(i.resolution, i.extent_m) for i in items}
    if len(res) != 1:
        raise FormatError(f"all IBS of a file must share one grid, got {sorted(res)}")
    ((R, e),) = res
    arrays: dict = {
        "format": np.array(FORMAT),
        "version": np.array(VERSION),
        "resolution": np.array(R),
        "extent_m": np.array(e),
        "scene": np.array(items[0].scene or ""),
        "T_table_ibs": np.stack([i.T_table_ibs for i in items]),
        "grasp_index": np.array([i.grasp_index for i in items]),
        "target": np.array([i.target or "" for i in items]),
    }
    for key in ("occupancy", "other", "thumb"):
        arrays[key], arrays[f"{key}_ptr"] = _csr([getattr(i, key) for i in items])
    if visible is not None:
        arrays["visible"] = np.asarray(visible, dtype=bool)
        arrays["views"] = np.array(views or [])
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(Path(path), buf.getvalue())


def load_ibs(path: str | Path) -> tuple[list[SparseIBS], np.ndarray | None, list[str]]:
    """The IBS of a file, the (V, N) visibility matrix (or None) and the view names."""
    path = Path(path)
    f = read_npz(
        path,
        "IBS",
        FORMAT,
        (VERSION,),
        (
            "T_table_ibs",
            "occupancy",
            "occupancy_ptr",
            "other",
            "other_ptr",
            "thumb",
            "thumb_ptr",
            "resolution",
            "extent_m",
        ),
    )
    with reading(path, _FIX):
        return _from_fields(f, f"{path} ({_FIX})")


_FIX = "delete it and rerun cadgrasp ibs (it recomputes missing label files)"


def _from_fields(f: dict, w: str) -> tuple[list[SparseIBS], np.ndarray | None, list[str]]:
    R, e = scalar(f, "resolution", int, w), scalar(f, "extent_m", float, w)
    if R < 2 or e <= 0:
        raise FormatError(f"{w}: invalid grid (resolution {R}, extent_m {e})")
    T = array_field(f, "T_table_ibs", "f", (None, 4, 4), w)
    n = len(T)
    grasp_index = array_field(f, "grasp_index", "iu", (n,), w) if "grasp_index" in f else np.arange(n)
    target = array_field(f, "target", "U", (n,), w) if "target" in f else np.full(n, "")
    scene = scalar(f, "scene", str, w, "") or None
    sets = {}
    for k in ("occupancy", "other", "thumb"):
        data = array_field(f, k, "iu", (None,), w)
        ptr = array_field(f, f"{k}_ptr", "iu", (n + 1,), w).astype(np.int64)
        if ptr[0] != 0 or ptr[-1] != len(data) or np.any(np.diff(ptr) < 0):
            raise FormatError(f"{w}: {k}_ptr is not a valid CSR pointer into {len(data)} voxel indices")
        if len(data) and (int(data.min()) < 0 or int(data.max()) >= R**3):
            raise FormatError(f"{w}: voxel index out of range for a {R}^3 grid; the file is corrupt")
        sets[k] = (data, ptr)
    items = [
        SparseIBS(
            T_table_ibs=T[i],
            resolution=R,
            extent_m=e,
            grasp_index=int(grasp_index[i]),
            target=str(target[i]) or None,
            scene=scene,
            **{k: data[ptr[i] : ptr[i + 1]].astype(np.int64) for k, (data, ptr) in sets.items()},
        )
        for i in range(n)
    ]
    views = [str(v) for v in array_field(f, "views", "U", (None,), w)] if "views" in f else []
    vis = array_field(f, "visible", "b", (len(views), n), w) if "visible" in f else None
    return items, vis, views
