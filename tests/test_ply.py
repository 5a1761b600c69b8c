"""The one PLY reader (``cadgrasp.formats.ply``) that meshes and point clouds share."""

import numpy as np
import pytest

from cadgrasp.camera import read_ply_points
from cadgrasp.errors import FormatError
from cadgrasp.formats.meshes import read_ply

V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64) * 0.05
QUAD_AND_TRI = [[0, 1, 2, 3], [0, 1, 4]]
FANNED = np.array([[0, 1, 2], [0, 2, 3], [0, 1, 4]])


def _header(fmt: str, between: str = "", face_extra: str = "") -> bytes:
    return (
        f"ply\nformat {fmt} 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
        f"property uchar red\n{between}element face 2\nproperty list uchar int vertex_indices\n{face_extra}"
        "end_header\n"
    ).encode()


def test_ascii_and_binary_meshes_read_alike_with_elements_and_lists_in_between(tmp_path):
    edge = "element edge 2\nproperty list uchar int vertex_pair\n"
    tex = "property list uchar float texcoord\n"
    rows = "\n".join(f"{x} {y} {z} 7" for x, y, z in V) + "\n"
    edges = "2 0 1\n2 1 2\n"
    faces = "4 0 1 2 3 8 0 0 1 0 1 1 0 1\n3 0 1 4 6 0 0 1 0 1 1\n"
    (tmp_path / "a.ply").write_bytes(_header("ascii", edge, tex) + (rows + edges + faces).encode())
    vert = np.zeros(5, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1")])
    vert["x"], vert["y"], vert["z"] = V.T
    body = vert.tobytes()
    for pair in ([0, 1], [1, 2]):
        body += np.uint8(2).tobytes() + np.array(pair, "<i4").tobytes()
    for poly in QUAD_AND_TRI:
        body += np.uint8(len(poly)).tobytes() + np.array(poly, "<i4").tobytes()
        body += np.uint8(2).tobytes() + np.zeros(2, "<f4").tobytes()
    (tmp_path / "b.ply").write_bytes(_header("binary_little_endian", edge, tex) + body)
    for name in ("a.ply", "b.ply"):
        V2, F2 = read_ply(tmp_path / name)
        np.testing.assert_allclose(V2, V, atol=1e-7)
        np.testing.assert_array_equal(F2, FANNED)
        np.testing.assert_allclose(read_ply_points(tmp_path / name), V, atol=1e-7)  # the cloud reader stops early


def test_all_triangle_binary_faces_take_the_vectorised_read(tmp_path):
    vert = np.zeros(5, [("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("red", "u1")])
    vert["x"], vert["y"], vert["z"] = V.T
    tris = np.array([[0, 1, 2], [0, 1, 4]])
    faces = b"".join(np.uint8(3).tobytes() + t.astype(">i4").tobytes() for t in tris)
    (tmp_path / "t.ply").write_bytes(_header("binary_big_endian") + vert.tobytes() + faces)
    V2, F2 = read_ply(tmp_path / "t.ply")
    np.testing.assert_allclose(V2, V, atol=1e-7)
    np.testing.assert_array_equal(F2, tris)
    (tmp_path / "cut.ply").write_bytes(_header("binary_big_endian") + vert.tobytes() + faces[:-5])
    with pytest.raises(FormatError, match="declares 2 face records, the file ends after 1"):
        read_ply(tmp_path / "cut.ply")
    bad = _header("ascii").replace(b"property float z", b"property quaternion z")
    (tmp_path / "type.ply").write_bytes(bad + b"0 0 0 1\n")
    with pytest.raises(FormatError, match="unknown PLY property type"):
        read_ply_points(tmp_path / "type.ply")
