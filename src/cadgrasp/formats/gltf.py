"""glTF 2.0 meshes: binary ``.glb`` and self-contained ``.gltf`` (buffers as ``data:`` URIs), read with numpy.

What a household-object export needs and nothing more: every triangle primitive (modes TRIANGLES, STRIP, FAN)
of the default scene, placed by its node's world transform (``matrix`` or translation / rotation / scale, down
the node tree), merged into one mesh. glTF lengths are metres by specification and its axes +Y up; the
coordinates are kept as written (the scene generator chooses the resting pose). Materials, textures, normals
and animations are ignored, as every other reader here ignores them.

Refused with a message naming the fix: Draco / meshopt compression, a ``.gltf`` whose buffers are separate
files (its content hash, the object's identity in scene files, would not cover them), and files whose
declared lengths do not fit their bytes (truncated).
"""

import base64
import json
import struct
from pathlib import Path

import numpy as np

from cadgrasp.errors import FormatError

Mesh = tuple[np.ndarray, np.ndarray]

GLB_MAGIC, JSON_CHUNK, BIN_CHUNK = b"glTF", 0x4E4F534A, 0x004E4942
COMPONENTS = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
NORMALIZED_MAX = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN = 4, 5, 6
COMPRESSION = ("KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_meshopt_compression")
FIX = "re-export it as an uncompressed .glb (or OBJ / STL / PLY) in metres"


def read_gltf(path: Path) -> Mesh:
    """Vertices (V, 3) float64 [file units, metres by spec] and triangles (T, 3) int64 of a .glb / .gltf."""
    data = path.read_bytes()
    if path.suffix.lower() == ".glb":
        doc, binary = _split_glb(path, data)
    else:
        try:
            doc = json.loads(data)
        except ValueError as exc:
            raise FormatError(f"{path}: not valid glTF JSON ({exc}); is it truncated? {FIX}") from exc
        binary = None
    if not isinstance(doc, dict) or not str(doc.get("asset", {}).get("version", "")).startswith("2"):
        raise FormatError(f"{path}: not a glTF 2.0 file (asset.version must be 2.x); {FIX}")
    used = set(doc.get("extensionsRequired", [])) | set(doc.get("extensionsUsed", []))
    if used & set(COMPRESSION):
        raise FormatError(f"{path}: compressed geometry ({', '.join(sorted(used & set(COMPRESSION)))}); {FIX}")
    buffers = [_buffer(path, doc, i, b, binary) for i, b in enumerate(doc.get("buffers", []))]
    Vs, Fs, n = [], [], 0
    for mesh_index, T_world_node in _mesh_instances(doc):
        for prim in doc["meshes"][mesh_index].get("primitives", []):
            mode = prim.get("mode", TRIANGLES)
            if mode not in (TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN) or "POSITION" not in prim.get("attributes", {}):
                continue  # points and lines hold no surface
            V = _accessor(path, doc, buffers, prim["attributes"]["POSITION"]).astype(np.float64).reshape(-1, 3)
            idx = (
                _accessor(path, doc, buffers, prim["indices"]).astype(np.int64).ravel()
                if "indices" in prim
                else np.arange(len(V), dtype=np.int64)
            )
            if len(idx) and (idx.min() < 0 or idx.max() >= len(V)):
                raise FormatError(f"{path}: a primitive's index references a vertex that does not exist; {FIX}")
            F = _triangles(idx, mode)
            Vs.append(V @ T_world_node[:3, :3].T + T_world_node[:3, 3])
            Fs.append(F + n)
            n += len(V)
    if not Fs or not sum(len(F) for F in Fs):
        raise FormatError(f"{path}: glTF file with no triangles (no mesh in its scene); {FIX}")
    return np.concatenate(Vs), np.concatenate(Fs)


def _split_glb(path: Path, data: bytes) -> tuple[dict, bytes | None]:
    if len(data) < 20 or data[:4] != GLB_MAGIC:
        raise FormatError(f"{path}: not a GLB file (no 'glTF' magic); {FIX}")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise FormatError(f"{path}: GLB version {version}; only glTF 2.0 is read; {FIX}")
    if length > len(data):
        raise FormatError(f"{path}: truncated GLB: the header declares {length} bytes, the file holds {len(data)}")
    doc, binary, at = None, None, 12
    while at + 8 <= length:
        size, kind = struct.unpack_from("<II", data, at)
        if at + 8 + size > length:
            raise FormatError(f"{path}: truncated GLB: a chunk of {size} bytes runs past the end of the file")
        chunk = data[at + 8 : at + 8 + size]
        if kind == JSON_CHUNK and doc is None:
            try:
                doc = json.loads(chunk)
            except ValueError as exc:
                raise FormatError(f"{path}: the GLB's JSON chunk is corrupt ({exc}); {FIX}") from exc
        elif kind == BIN_CHUNK and binary is None:
            binary = chunk
        at += 8 + size
    if doc is None:
        raise FormatError(f"{path}: GLB without a JSON chunk; {FIX}")
    return doc, binary


def _buffer(path: Path, doc: dict, i: int, buf: dict, binary: bytes | None) -> bytes:
    uri = buf.get("uri")
    if uri is None:
        if binary is None:
            raise FormatError(f"{path}: buffer {i} refers to the GLB binary chunk, which is missing; {FIX}")
        data = binary
    elif uri.startswith("data:"):
        try:
            data = base64.b64decode(uri.split(",", 1)[1], validate=False)
        except (IndexError, ValueError) as exc:
            raise FormatError(f"{path}: buffer {i} has a corrupt data URI ({exc}); {FIX}") from exc
    else:
        raise FormatError(
            f"{path}: buffer {i} is a separate file ({uri!r}); give a self-contained .glb (one file, so its "
            f"content hash identifies the object), e.g. export GLB from your tool"
        )
    if len(data) < buf.get("byteLength", 0):
        raise FormatError(f"{path}: truncated: buffer {i} declares {buf['byteLength']} bytes, holds {len(data)}")
    return data


def _accessor(path: Path, doc: dict, buffers: list[bytes], k: int) -> np.ndarray:
    acc = doc["accessors"][k]
    if "sparse" in acc:
        raise FormatError(f"{path}: accessor {k} is sparse (morph-target style data), not read here; {FIX}")
    ctype, width, count = acc["componentType"], WIDTH[acc["type"]], int(acc["count"])
    dtype = np.dtype(COMPONENTS[ctype])
    if "bufferView" not in acc:
        return np.zeros((count, width), dtype)
    view = doc["bufferViews"][acc["bufferView"]]
    buf = buffers[view["buffer"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    stride = view.get("byteStride") or dtype.itemsize * width
    end = start + stride * (count - 1) + dtype.itemsize * width if count else start
    if end > view.get("byteOffset", 0) + view["byteLength"] or end > len(buf):
        raise FormatError(f"{path}: truncated or corrupt: accessor {k} reads past the end of its buffer; {FIX}")
    out = np.ndarray((count, width), dtype, buffer=buf, offset=start, strides=(stride, dtype.itemsize)).copy()
    if acc.get("normalized") and ctype in NORMALIZED_MAX:
        out = np.maximum(out.astype(np.float64) / NORMALIZED_MAX[ctype], -1.0)
    return out


def _triangles(idx: np.ndarray, mode: int) -> np.ndarray:
    if mode == TRIANGLES:
        return idx[: len(idx) // 3 * 3].reshape(-1, 3)
    if len(idx) < 3:
        return np.zeros((0, 3), np.int64)
    if mode == TRIANGLE_FAN:
        return np.stack([np.full(len(idx) - 2, idx[0]), idx[1:-1], idx[2:]], 1)
    tri = np.stack([idx[:-2], idx[1:-1], idx[2:]], 1)
    tri[1::2, [0, 1]] = tri[1::2, [1, 0]]  # every other strip triangle flips, to keep the winding
    return tri


def _mesh_instances(doc: dict) -> list[tuple[int, np.ndarray]]:
    """(mesh index, T_world_node (4, 4)) for every node of the default scene that holds a mesh."""
    nodes = doc.get("nodes", [])
    scenes = doc.get("scenes")
    if not scenes:  # no scene graph: every mesh once, untransformed
        return [(m, np.eye(4)) for m in range(len(doc.get("meshes", [])))]
    roots = scenes[doc.get("scene", 0)].get("nodes", [])
    out, stack, seen = [], [(r, np.eye(4)) for r in roots], set()
    while stack:
        i, T_world_parent = stack.pop()
        if i in seen:
            raise FormatError("glTF node graph has a cycle; re-export the file")
        seen.add(i)
        T_world_node = T_world_parent @ _local(nodes[i])
        if "mesh" in nodes[i]:
            out.append((nodes[i]["mesh"], T_world_node))
        stack.extend((c, T_world_node) for c in nodes[i].get("children", []))
    return out


def _local(node: dict) -> np.ndarray:
    """T_parent_node of a glTF node: its column-major ``matrix``, else T * R * S."""
    if "matrix" in node:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T
    x, y, z, w = node.get("rotation", (0.0, 0.0, 0.0, 1.0))
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    T = np.eye(4)
    T[:3, :3] = R * np.asarray(node.get("scale", (1.0, 1.0, 1.0)), dtype=np.float64)[None, :]
    T[:3, 3] = node.get("translation", (0.0, 0.0, 0.0))
    return T
