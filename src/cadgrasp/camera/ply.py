"""Point-cloud PLY: read the vertex x, y, z (ascii, binary little or big endian), write ascii or binary.

Other vertex properties (colour, normals, ...) are skipped; so are elements after ``vertex`` (faces). Elements
before ``vertex`` are skipped when their size is known (scalar properties, or any element in ascii).
"""

from pathlib import Path

import numpy as np

from cadgrasp.errors import FormatError

_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_FIX = "re-export the cloud as a PLY with vertex x, y, z (e.g. Open3D o3d.io.write_point_cloud) or save an (N, 3) .npy"


def read_ply_points(path: str | Path) -> np.ndarray:
    """(N, 3) float64 vertex positions of a PLY file (units as stored)."""
    path = Path(path)
    data = path.read_bytes()
    if not data.startswith(b"ply"):
        raise FormatError(f"{path}: not a PLY file (it does not start with 'ply'); {_FIX}")
    end = data.find(b"end_header")
    nl = data.find(b"\n", end)
    if end < 0 or nl < 0:
        raise FormatError(f"{path}: corrupt PLY header (no 'end_header' line); {_FIX}")
    fmt, elements = None, []  # elements: [name, count, [(type, name) | ("list", count_t, item_t, name)]]
    for line in data[:end].decode("ascii", errors="replace").splitlines()[1:]:
        p = line.split()
        if not p or p[0] in ("comment", "obj_info"):
            continue
        try:
            if p[0] == "format":
                fmt = p[1]
            elif p[0] == "element":
                elements.append([p[1], int(p[2]), []])
            elif p[0] == "property" and elements:
                elements[-1][2].append(tuple(p[1:5] if p[1] == "list" else p[1:3]))
        except (IndexError, ValueError) as exc:
            raise FormatError(f"{path}: corrupt PLY header line {line!r}; {_FIX}") from exc
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise FormatError(f"{path}: unknown PLY format {fmt!r} (ascii or binary_little/big_endian); {_FIX}")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise FormatError(f"{path}: the PLY has no 'vertex' element; {_FIX}")
    vi = names.index("vertex")
    _, count, props = elements[vi]
    if count < 0:
        raise FormatError(f"{path}: negative vertex count {count}; {_FIX}")
    pnames = [pr[-1] for pr in props]
    if not all(a in pnames for a in "xyz"):
        raise FormatError(f"{path}: the vertex element has properties {pnames}, not x, y and z; {_FIX}")
    for pr in props:
        if pr[0] == "list" or pr[0] not in _TYPES:
            raise FormatError(f"{path}: vertex property {pr} is not a plain number type; {_FIX}")
    body = data[nl + 1 :]
    if fmt == "ascii":
        return _ascii(path, body, elements, vi)
    endian = "<" if fmt == "binary_little_endian" else ">"
    off = 0
    for name, n, prs in elements[:vi]:
        if any(pr[0] == "list" for pr in prs):
            raise FormatError(
                f"{path}: element {name!r} with list properties precedes 'vertex' in a binary PLY; {_FIX}"
            )
        off += n * np.dtype([(pr[1], endian + _TYPES[pr[0]]) for pr in prs]).itemsize
    dt = np.dtype([(pr[1], endian + _TYPES[pr[0]]) for pr in props])
    if off + dt.itemsize * count > len(body):
        raise FormatError(
            f"{path}: the binary PLY is truncated (header says {count} vertices, the file holds "
            f"{max(0, len(body) - off) // dt.itemsize}); {_FIX}"
        )
    arr = np.frombuffer(body, dtype=dt, count=count, offset=off)
    return np.stack([arr[a].astype(np.float64) for a in "xyz"], 1)


def _ascii(path: Path, body: bytes, elements: list, vi: int) -> np.ndarray:
    lines = body.decode("ascii", errors="replace").splitlines()
    start = sum(e[1] for e in elements[:vi])  # ascii elements are one line per item
    _, count, props = elements[vi]
    rows = [ln for ln in lines[start : start + count]]
    if len(rows) < count:
        raise FormatError(
            f"{path}: the ascii PLY is truncated (header says {count} vertices, found {len(rows)}); {_FIX}"
        )
    cols = [[pr[-1] for pr in props].index(a) for a in "xyz"]
    try:
        table = np.array([r.split() for r in rows], dtype=np.float64) if count else np.zeros((0, len(props)))
    except ValueError as exc:  # ragged rows or non-numbers
        raise FormatError(f"{path}: corrupt ascii PLY vertex rows ({exc}); {_FIX}") from exc
    if table.ndim != 2 or table.shape[1] != len(props):
        raise FormatError(f"{path}: ascii PLY vertex rows do not have {len(props)} values each; {_FIX}")
    return table[:, cols]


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
