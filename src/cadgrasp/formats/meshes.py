"""Minimal mesh readers and writers (OBJ with groups, STL, PLY; glTF in ``formats.gltf``) so that no mesh library
is required.

Every reader returns vertices (V, 3) float64 and triangles (T, 3) int64, polygons fan-triangulated.
"""

import struct
from pathlib import Path

import mujoco
import numpy as np

from cadgrasp.errors import FormatError
from cadgrasp.formats._io import reading
from cadgrasp.formats.ply import fan, read_ply_data

Mesh = tuple[np.ndarray, np.ndarray]


_FIX = "re-export the mesh (OBJ, STL, PLY or GLB, metres) from your CAD or mesh tool"


def _existing(path: str | Path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"mesh file {path} does not exist")
    if path.stat().st_size == 0:
        raise FormatError(f"{path}: empty file (0 bytes); was the download or export interrupted? {_FIX}")
    return path


def ends_mid_line(path: str | Path) -> bool:
    """True when a text file's last line has no newline: with an open surface, the mark of a file cut short."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        if f.tell() == 0:
            return False
        f.seek(-1, 2)
        return f.read(1) not in (b"\n", b"\r")


def _checked(path: Path, V: np.ndarray, F: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """Finite vertices, faces that index existing vertices: what every caller assumes of a mesh."""
    V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(V)):
        raise FormatError(f"{path}: {int((~np.isfinite(V)).any(1).sum())} vertices are NaN or infinite; {_FIX}")
    if F is not None and len(F) and (F.min() < 0 or F.max() >= len(V)):
        raise FormatError(f"{path}: a face references a vertex that does not exist; {_FIX}")
    return V, F


def read_obj_groups(path: str | Path) -> list[tuple[str, Mesh]]:
    """An OBJ file's ``o``/``g`` groups, each as its own mesh with its own vertex list."""
    path = _existing(path)
    with reading(path, _FIX):
        return _read_obj_groups(path)


def _read_obj_groups(path: Path) -> list[tuple[str, Mesh]]:
    verts: list[list[float]] = []
    groups: list[tuple[str, list[tuple[int, int, int]]]] = [("default", [])]
    forward: list[tuple[int, int]] = []  # (line, largest index) of faces naming a vertex not yet read
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError as exc:
        raise FormatError(f"cannot read mesh {path}: {exc}") from exc
    for ln, line in enumerate(lines, 1):
        parts = line.split()
        if not parts:
            continue
        tag = parts[0]
        last = ln == len(lines)
        try:
            if tag == "v":
                if len(parts) < 4:
                    raise FormatError(
                        f"{path}:{ln}: vertex {line.strip()!r} has fewer than 3 coordinates"
                        + ("; the file is truncated (cut in its last line)" if last else "")
                    )
                verts.append([float(x) for x in parts[1:4]])
            elif tag in ("o", "g"):
                groups.append((" ".join(parts[1:]) or f"group{len(groups)}", []))
            elif tag == "f":
                if len(parts) < 4:
                    raise FormatError(
                        f"{path}:{ln}: face {line.strip()!r} has fewer than 3 vertices"
                        + ("; the file is truncated (cut in its face section)" if last else "")
                    )
                idx = []
                for tok in parts[1:]:
                    i = int(tok.split("/")[0])
                    idx.append(i - 1 if i > 0 else len(verts) + i)
                if max(idx) >= len(verts):
                    forward.append((ln, max(idx)))
                groups[-1][1].extend(fan(idx))
        except FormatError:
            raise
        except (ValueError, IndexError) as exc:
            raise FormatError(f"{path}:{ln}: cannot parse {line.strip()!r}") from exc
    V, _ = _checked(path, np.asarray(verts, dtype=np.float64).reshape(-1, 3), None)
    bad = [(ln, i) for ln, i in forward if i >= len(V)]
    if bad:
        raise FormatError(
            f"{path}:{bad[0][0]}: a face references vertex {bad[0][1] + 1} but the file has only {len(V)} vertices "
            f"({len(bad)} such faces); the file is truncated or corrupt; {_FIX}"
        )
    out = []
    for name, faces in groups:
        if not faces:
            continue
        F = np.asarray(faces, dtype=np.int64)
        if F.min() < 0:
            raise FormatError(f"{path}: group {name!r} references a vertex that does not exist (negative index)")
        used, inv = np.unique(F, return_inverse=True)
        out.append((name, (V[used], inv.reshape(-1, 3))))
    if not out:
        if not len(V):
            raise FormatError(f"{path}: no vertices and no faces: the file is empty or not an OBJ mesh; {_FIX}")
        raise FormatError(
            f"{path}: {len(V)} vertices but no faces (a point cloud, or a file cut before its face section); {_FIX}"
        )
    return out


def read_stl(path: str | Path) -> Mesh:
    """STL (binary or ascii): vertices (V, 3) merged by position and triangles (T, 3)."""
    path = _existing(path)
    with reading(path, _FIX):
        V, F = _read_stl(path)
    return _checked(path, V, F)


def _read_stl(path: Path) -> Mesh:
    data = path.read_bytes()
    ascii_like = data[:5].lower() == b"solid" and b"facet" in data[:4096]
    if len(data) >= 84 and not ascii_like:
        (n,) = struct.unpack("<I", data[80:84])
        have = (len(data) - 84) // 50
        if have < n:
            raise FormatError(
                f"{path}: truncated binary STL: the header declares {n} triangles, the file holds {have} complete "
                f"ones{' and ends mid-record' if (len(data) - 84) % 50 else ''}; {_FIX}"
            )
        # trailing bytes after the declared triangles (some exporters pad) are ignored
        rec = np.frombuffer(
            data[84 : 84 + 50 * n], dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
        )
        if not n:
            raise FormatError(f"{path}: binary STL with 0 triangles (an empty mesh); {_FIX}")
        tri = rec["v"].astype(np.float64).reshape(-1, 3)
        V, inv = np.unique(tri, axis=0, return_inverse=True)
        return V, inv.reshape(-1, 3)
    text = data.decode(errors="replace")
    verts = [[float(x) for x in ln.split()[1:4]] for ln in text.splitlines() if ln.strip().startswith("vertex")]
    if not verts:
        raise FormatError(f"{path}: STL file with no triangles (empty, or not an STL file); {_FIX}")
    if len(verts) % 3 or "endsolid" not in text[-4096:]:
        raise FormatError(f"{path}: truncated ascii STL (no closing 'endsolid', or a facet cut short); {_FIX}")
    V, inv = np.unique(np.asarray(verts), axis=0, return_inverse=True)
    return V, inv.reshape(-1, 3)


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """PLY (ascii or binary little/big endian): vertices (V, 3) and triangles (T, 3) or None."""
    path = _existing(path)
    with reading(path, _FIX):
        V, F = read_ply_data(path, _FIX)
    return _checked(path, V, F)


def read_mesh(path: str | Path) -> Mesh:
    """Any supported mesh file as one mesh (OBJ groups merged)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        groups = read_obj_groups(path)
        Vs, Fs, n = [], [], 0
        for _, (V, F) in groups:
            Vs.append(V)
            Fs.append(F + n)
            n += len(V)
        return np.concatenate(Vs), np.concatenate(Fs)
    if suffix == ".stl":
        return read_stl(path)
    if suffix == ".ply":
        V, F = read_ply(path)
        if F is None or not len(F):
            raise FormatError(f"{path}: PLY file has no faces; a mesh is needed here")
        return V, F
    if suffix in (".glb", ".gltf"):
        from cadgrasp.formats.gltf import read_gltf

        path = _existing(path)
        with reading(path, _FIX):
            V, F = read_gltf(path)
        return _checked(path, V, F)
    raise FormatError(f"{path}: unsupported mesh format {suffix!r}; use .obj, .stl, .ply or .glb")


def write_obj(path: str | Path, parts: list[Mesh], names: list[str] | None = None) -> None:
    """Write meshes as groups of one OBJ file (atomically)."""
    from cadgrasp.formats._io import atomic_write_bytes

    lines, n = [], 0
    for k, (V, F) in enumerate(parts):
        lines.append(f"o {names[k] if names else f'convex_{k}'}")
        lines.extend(f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in V)
        lines.extend(f"f {a + 1 + n} {b + 1 + n} {c + 1 + n}" for a, b, c in F)
        n += len(V)
    atomic_write_bytes(Path(path), ("\n".join(lines) + "\n").encode())


def mesh_volume(V: np.ndarray, F: np.ndarray) -> float:
    """Signed volume by the divergence theorem (positive for outward-oriented closed meshes)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def convex_hull_volume(V: np.ndarray, F: np.ndarray) -> float:
    """Volume [m^3] of the convex hull of a mesh, computed by MuJoCo's own hull (no SciPy needed)."""
    spec = mujoco.MjSpec()
    spec.add_mesh(
        name="m",
        uservert=V.ravel().tolist(),
        userface=F.ravel().tolist(),
        inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_CONVEX,
    )
    body = spec.worldbody.add_body(name="b")
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="m", density=1.0)
    try:
        m = spec.compile()
    except Exception as exc:
        raise FormatError(f"MuJoCo cannot build a convex hull of this mesh: {exc}") from exc
    return float(m.body_mass[1])


def weld(V: np.ndarray, F: np.ndarray, tol: float = 1e-9) -> Mesh:
    """Vertices merged by position (within ``tol`` of the mesh's extent), faces re-indexed; degenerate faces
    (two equal corners) dropped. Exporters duplicate positions at texture seams, which would read as holes."""
    scale = max(float(np.ptp(V, axis=0).max()), 1e-12)
    key = np.round((V - V.min(0)) / (scale * tol)).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    F2 = inv.reshape(-1)[F]
    ok = (F2[:, 0] != F2[:, 1]) & (F2[:, 1] != F2[:, 2]) & (F2[:, 0] != F2[:, 2])
    return V[first], F2[ok]


def boundary_edges(V: np.ndarray, F: np.ndarray) -> int:
    """Edges not shared by exactly two faces after welding: 0 for a closed (watertight) surface."""
    _, F = weld(V, F)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts != 2).sum())


def convex_hull(V: np.ndarray) -> Mesh:
    """The convex hull as a triangle mesh with outward faces (vertices (H, 3), triangles (T, 3))."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(np.asarray(V, dtype=np.float64))
    except (QhullError, ValueError) as exc:
        raise FormatError(f"the mesh is flat or degenerate: no convex hull ({exc.__class__.__name__}); {_FIX}") from exc
    used, inv = np.unique(hull.simplices, return_inverse=True)
    Vh, Fh = V[used], inv.reshape(-1, 3)
    # qhull's simplices are not consistently oriented: flip those whose normal points inwards
    c = Vh.mean(0)
    n = np.cross(Vh[Fh[:, 1]] - Vh[Fh[:, 0]], Vh[Fh[:, 2]] - Vh[Fh[:, 0]])
    inward = np.einsum("ij,ij->i", n, Vh[Fh[:, 0]] - c) < 0
    Fh[inward] = Fh[inward][:, [0, 2, 1]]
    return Vh, Fh
