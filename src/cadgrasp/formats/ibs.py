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
from cadgrasp.formats._io import atomic_write_bytes, read_npz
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
    R, e = int(f["resolution"]), float(f["extent_m"])
    n = len(f["T_table_ibs"])
    if R**3 <= int(max(f["occupancy"].max(initial=0), f["other"].max(initial=0), f["thumb"].max(initial=0))):
        raise FormatError(f"{path}: voxel index out of range for a {R}^3 grid; the file is corrupt")
    items = []
    for i in range(n):
        sl = {
            k: f[k][f[f"{k}_ptr"][i] : f[f"{k}_ptr"][i + 1]].astype(np.int64) for k in ("occupancy", "other", "thumb")
        }
        items.append(
            SparseIBS(
                T_table_ibs=f["T_table_ibs"][i],
                resolution=R,
                extent_m=e,
                grasp_index=int(f["grasp_index"][i]),
                target=str(f["target"][i]) or None,
                scene=str(f["scene"]) or None,
                **sl,
            )
        )
    vis = f.get("visible")
    return items, vis, [str(v) for v in f.get("views", [])]
