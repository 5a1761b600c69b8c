"""Point-cloud PLY: read the vertex x, y, z (ascii, binary little or big endian), write ascii or binary.

Other vertex properties (colour, normals, ...) are skipped; so are the elements after ``vertex`` (faces).
"""

from pathlib import Path

import numpy as np

from cadgrasp.formats._io import reading
from cadgrasp.formats.ply import read_ply_data

_FIX = "re-export the cloud as a PLY with vertex x, y, z (e.g. Open3D o3d.io.write_point_cloud) or save an (N, 3) .npy"


def read_ply_points(path: str | Path) -> np.ndarray:
    """(N, 3) float64 vertex positions of a PLY file (units as stored; non-finite points kept for the caller to
    count), read by the project's one PLY reader (:func:`cadgrasp.formats.ply.read_ply_data`)."""
    path = Path(path)
    with reading(path, _FIX):
        V, _ = read_ply_data(path, _FIX, faces=False)
    return V


def write_ply_points(points: np.ndarray, path: str | Path, binary: bool = True) -> Path:
    """Write (N, 3) points [m] as a PLY point cloud (float32 x, y, z; binary little endian or ascii)."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fmt = "binary_little_endian" if binary else "ascii"
    header = (
        f"ply\nformat {fmt} 1.0\ncomment cadgrasp point cloud [m]\nelement vertex {len(pts)}\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    ).encode()
    if binary:
        body = pts.astype("<f4").tobytes()
    else:
        body = "".join(f"{x:.7g} {y:.7g} {z:.7g}\n" for x, y, z in pts.tolist()).encode()
    path.write_bytes(header + body)
    return path
