"""The one PLY reader: vertex x, y, z and (optionally) triangulated faces, ascii or binary little / big endian.

Meshes (``formats.meshes.read_ply``) and point clouds (``camera.read_ply_points``) both read through
:func:`read_ply_data`, each with its own fix in the messages. Other vertex properties (normals, colour, ...) and
other elements are skipped; a cloud reader stops after the vertices. Every cut names the element, the declared
count and how many records the file holds.
"""

from pathlib import Path

import numpy as np

from cadgrasp.errors import FormatError

TYPES = {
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
FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")

Element = tuple[str, int, list[tuple[str, ...]]]
"""(name, count, properties): a property is (type, name) or ("list", count type, item type, name)."""


def read_ply_data(path: Path, fix: str, faces: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertices (V, 3) float64 (units as stored) and, with ``faces``, triangles (T, 3) int64 (polygons fanned)
    or None when the file has no face element."""
    data = path.read_bytes()
    if not data.startswith(b"ply"):
        raise FormatError(f"{path}: not a PLY file (it does not start with 'ply'); {fix}")
    end = data.find(b"end_header")
    nl = data.find(b"\n", end)
    if end < 0 or nl < 0:
        raise FormatError(f"{path}: corrupt PLY header (no 'end_header' line); {fix}")
    fmt, elements = _header(path, data[:end].decode("ascii", errors="replace"), fix)
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise FormatError(f"{path}: the PLY has no 'vertex' element; {fix}")
    props = elements[names.index("vertex")][2]
    pnames = [pr[-1] for pr in props]
    if not all(a in pnames for a in "xyz"):
        raise FormatError(f"{path}: the vertex element has properties {pnames}, not x, y and z; {fix}")
    for pr in props:
        if pr[0] == "list" or pr[0] not in TYPES:
            raise FormatError(f"{path}: vertex property {pr} is not a plain number type; {fix}")
    body = data[nl + 1 :]
    if fmt == "ascii":
        return _ascii(path, body, elements, faces, fix)
    return _binary(path, body, elements, "<" if fmt == "binary_little_endian" else ">", faces, fix)


def _header(path: Path, text: str, fix: str) -> tuple[str, list[Element]]:
    fmt, elements = None, []
    for line in text.splitlines()[1:]:
        p = line.split()
        if not p or p[0] in ("comment", "obj_info"):
            continue
        try:
            if p[0] == "format":
                fmt = p[1]
            elif p[0] == "element":
                if int(p[2]) < 0:
                    raise FormatError(f"{path}: negative PLY element count {p[2]}; {fix}")
                elements.append((p[1], int(p[2]), []))
            elif p[0] == "property" and elements:
                pr = tuple(p[1:5] if p[1] == "list" else p[1:3])
                if any(t not in TYPES for t in (pr[1:3] if pr[0] == "list" else pr[:1])) or len(pr) < 2:
                    raise FormatError(f"{path}: unknown PLY property type in {line!r}; {fix}")
                elements[-1][2].append(pr)
        except FormatError:
            raise
        except (IndexError, ValueError) as exc:
            raise FormatError(f"{path}: corrupt PLY header line {line!r}; {fix}") from exc
    if fmt not in FORMATS:
        raise FormatError(f"{path}: unknown PLY format {fmt!r} (ascii or binary_little/big_endian); {fix}")
    return fmt, elements


def _cut(path: Path, name: str, count: int, done: int, fix: str) -> FormatError:
    return FormatError(
        f"{path}: truncated PLY: the header declares {count} {name} records, the file ends after {done}; {fix}"
    )


def _vertices(props: list[tuple[str, ...]], table: np.ndarray) -> np.ndarray:
    cols = [[pr[-1] for pr in props].index(a) for a in "xyz"]
    return table[:, cols].astype(np.float64)


def fan(poly: list[int]) -> list[tuple[int, int, int]]:
    """One polygon's fan triangulation (the OBJ reader's too)."""
    return [(poly[0], poly[i], poly[i + 1]) for i in range(1, len(poly) - 1)]


def _fan(lists: list[list[int]]) -> np.ndarray:
    return np.asarray([t for poly in lists for t in fan(poly)], dtype=np.int64).reshape(-1, 3)


def _ascii(path, body, elements, faces, fix):
    tokens = body.split()
    pos, V, F = 0, None, None
    for name, count, props in _needed(elements, faces):
        if all(pr[0] != "list" for pr in props):
            k = len(props)
            have = max(0, len(tokens) - pos) // k if k else count
            if have < count:
                raise _cut(path, name, count, have, fix)
            chunk = tokens[pos : pos + count * k]
            pos += count * k
            if name == "vertex":
                try:
                    table = np.array(chunk, dtype=np.bytes_).astype(np.float64).reshape(count, k)
                except ValueError as exc:
                    raise FormatError(f"{path}: corrupt ascii PLY vertex rows ({exc}); {fix}") from exc
                V = _vertices(props, table)
            continue
        lists = []
        for r in range(count):
            row_list = None
            for pr in props:
                if pos >= len(tokens):
                    raise _cut(path, name, count, r, fix)
                if pr[0] == "list":
                    n = int(tokens[pos])
                    if n < 0 or pos + 1 + n > len(tokens):
                        raise _cut(path, name, count, r, fix)
                    if row_list is None:  # the first list is the vertex indices (texture lists may follow)
                        row_list = [int(float(t)) for t in tokens[pos + 1 : pos + 1 + n]]
                    pos += 1 + n
                else:
                    pos += 1
            lists.append(row_list)
        if name == "face":
            F = _fan(lists)
    return V, F


def _binary(path, body, elements, endian, faces, fix):
    off, V, F = 0, None, None
    for name, count, props in _needed(elements, faces):
        if all(pr[0] != "list" for pr in props):
            dt = np.dtype([(pr[1], endian + TYPES[pr[0]]) for pr in props])
            if off + dt.itemsize * count > len(body):
                raise _cut(path, name, count, max(0, len(body) - off) // max(dt.itemsize, 1), fix)
            if name == "vertex":
                arr = np.frombuffer(body, dtype=dt, count=count, offset=off)
                V = np.stack([arr[a].astype(np.float64) for a in "xyz"], 1)
            off += dt.itemsize * count
            continue
        fast = _triangle_lists(body, off, count, props, endian) if name == "face" else None
        if fast is not None:
            F, off = fast
            continue
        lists = []
        for r in range(count):
            row_list = None
            for pr in props:
                if off >= len(body):
                    raise _cut(path, name, count, r, fix)
                if pr[0] == "list":
                    ct, it = np.dtype(endian + TYPES[pr[1]]), np.dtype(endian + TYPES[pr[2]])
                    n = int(np.frombuffer(body, ct, 1, off)[0])
                    off += ct.itemsize
                    if n < 0 or off + it.itemsize * n > len(body):
                        raise _cut(path, name, count, r, fix)
                    if row_list is None:
                        row_list = np.frombuffer(body, it, n, off).astype(np.int64).tolist()
                    off += it.itemsize * n
                else:
                    off += np.dtype(endian + TYPES[pr[0]]).itemsize
            lists.append(row_list)
        if name == "face":
            F = _fan(lists)
    return V, F


def _needed(elements: list[Element], faces: bool) -> list[Element]:
    """The elements up to the last one read (the vertices, and the faces when asked for): the records of those
    in between are walked over, those after are never parsed."""
    names = [e[0] for e in elements]
    last = names.index("vertex")
    if faces and "face" in names:
        last = max(last, names.index("face"))
    return elements[: last + 1]


def _triangle_lists(body, off, count, props, endian):
    """Faces that are all triangles (the common case) in one numpy read: (T, 3) and the new offset, else None."""
    if len(props) != 1 or props[0][0] != "list" or not count:
        return None
    ct, it = np.dtype(endian + TYPES[props[0][1]]), np.dtype(endian + TYPES[props[0][2]])
    dt = np.dtype([("n", ct), ("i", it, (3,))])
    if off + dt.itemsize * count > len(body):
        return None
    arr = np.frombuffer(body, dtype=dt, count=count, offset=off)
    if not np.all(arr["n"] == 3):
        return None
    return arr["i"].astype(np.int64), off + dt.itemsize * count
