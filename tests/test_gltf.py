"""glTF / GLB meshes (``cadgrasp.formats.gltf``): files written here byte by byte from the specification."""

import base64
import json
import struct

import mujoco
import numpy as np
import pytest

from cadgrasp.errors import FormatError
from cadgrasp.formats.meshes import mesh_volume, read_mesh
from cadgrasp.objects.user_meshes import UserMeshSet


def _box(half=(0.02, 0.03, 0.04)):
    V = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64) * half
    F = np.array(
        [[0, 1, 2], [1, 3, 2], [4, 6, 5], [5, 6, 7], [0, 4, 1], [1, 4, 5], [2, 3, 6], [3, 7, 6]]
        + [[0, 2, 4], [2, 6, 4], [1, 5, 3], [3, 5, 7]]
    )
    if mesh_volume(V, F) < 0:
        F = F[:, [0, 2, 1]]
    return V, F


def _gltf(V, F, node=None, index_type=5125, interleave=False, extra=None):
    """(json dict, binary) of one mesh: positions float32, indices of ``index_type`` (5123 uint16 / 5125 uint32)."""
    idx = F.astype({5123: "<u2", 5125: "<u4"}[index_type]).tobytes()
    idx += b"\0" * (-len(idx) % 4)
    pos = V.astype("<f4")
    if interleave:  # position + a 4-byte pad per vertex: byteStride 16
        pos_bytes = np.concatenate([pos, np.zeros((len(pos), 1), "<f4")], 1).tobytes()
    else:
        pos_bytes = pos.tobytes()
    binary = idx + pos_bytes
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, **(node or {})}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 1}, "indices": 0, "mode": 4}]}],
        "buffers": [{"byteLength": len(binary)}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": len(idx)},
            {
                "buffer": 0,
                "byteOffset": len(idx),
                "byteLength": len(pos_bytes),
                **({"byteStride": 16} if interleave else {}),
            },
        ],
        "accessors": [
            {"bufferView": 0, "componentType": index_type, "count": int(F.size), "type": "SCALAR"},
            {"bufferView": 1, "componentType": 5126, "count": len(V), "type": "VEC3"},
        ],
        **(extra or {}),
    }
    return doc, binary


def _glb(doc, binary):
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(binary), 0x004E4942) + binary
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


def test_glb_reads_the_mesh_placed_by_its_node_transform(tmp_path):
    V, F = _box()
    q_xyzw = np.array([0.1, -0.3, 0.2, 0.9])
    q_xyzw /= np.linalg.norm(q_xyzw)
    node = {"translation": [0.1, -0.2, 0.3], "rotation": q_xyzw.tolist(), "scale": [2.0, 1.0, 0.5]}
    (tmp_path / "box.glb").write_bytes(_glb(*_gltf(V, F, node)))
    V2, F2 = read_mesh(tmp_path / "box.glb")
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.roll(q_xyzw, 1))  # MuJoCo's quaternions are w, x, y, z: an independent reference
    expect = (V * [2.0, 1.0, 0.5]) @ R.reshape(3, 3).T + [0.1, -0.2, 0.3]
    np.testing.assert_allclose(V2, expect, atol=1e-6)
    np.testing.assert_array_equal(F2, F)
    assert mesh_volume(V2, F2) == pytest.approx(mesh_volume(V, F) * 1.0, rel=1e-5)  # det(S) = 1


def test_interleaved_uint16_matrix_node_and_gltf_data_uri_agree(tmp_path):
    V, F = _box()
    M = np.eye(4)
    M[:3, 3] = [0.0, 0.05, 0.0]
    doc, binary = _gltf(V, F, {"matrix": M.T.ravel().tolist()}, index_type=5123, interleave=True)
    (tmp_path / "a.glb").write_bytes(_glb(doc, binary))
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(binary).decode()
    (tmp_path / "a.gltf").write_text(json.dumps(doc))
    for name in ("a.glb", "a.gltf"):
        V2, F2 = read_mesh(tmp_path / name)
        np.testing.assert_allclose(V2, V + [0.0, 0.05, 0.0], atol=1e-6)
        np.testing.assert_array_equal(F2, F)


def test_triangle_strip_keeps_one_winding(tmp_path):
    V = np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0], [2, 0, 0]], dtype=np.float64) * 0.05
    doc, binary = _gltf(V, np.arange(5)[None])
    doc["meshes"][0]["primitives"][0]["mode"] = 5
    doc["accessors"][0]["count"] = 5
    (tmp_path / "s.glb").write_bytes(_glb(doc, binary))
    V2, F2 = read_mesh(tmp_path / "s.glb")
    assert len(F2) == 3
    n = np.cross(V2[F2[:, 1]] - V2[F2[:, 0]], V2[F2[:, 2]] - V2[F2[:, 0]])
    assert np.all(np.sign(n[:, 2]) == np.sign(n[0, 2])) and n[0, 2] != 0


def test_bad_gltf_files_name_the_problem(tmp_path):
    V, F = _box()
    good = _glb(*_gltf(V, F))
    cases = {
        "cut.glb": (good[: len(good) - 40], "truncated"),
        "magic.glb": (b"glTX" + good[4:], "not a GLB"),
        "draco.glb": (_glb(*_gltf(V, F, extra={"extensionsRequired": ["KHR_draco_mesh_compression"]})), "compressed"),
    }
    doc, binary = _gltf(V, F)
    doc["buffers"][0]["uri"] = "box.bin"
    (tmp_path / "ext.gltf").write_text(json.dumps(doc))
    doc, binary = _gltf(V, F)
    doc["accessors"][1]["count"] = 1000  # reads past its buffer view
    cases["past.glb"] = (_glb(doc, binary), "past the end")
    doc, binary = _gltf(V, F)
    doc["meshes"][0]["primitives"][0]["mode"] = 1  # lines only
    cases["lines.glb"] = (_glb(doc, binary), "no triangles")
    for name, (data, _) in cases.items():
        (tmp_path / name).write_bytes(data)
    cases["ext.gltf"] = (None, "self-contained")
    (tmp_path / "bad.gltf").write_text('{"asset": {"version": "2.0"}, "mesh')
    cases["bad.gltf"] = (None, "not valid glTF JSON")
    for name, (_, words) in cases.items():
        with pytest.raises(FormatError, match=words) as err:
            read_mesh(tmp_path / name)
        assert name in str(err.value)


def test_a_user_folder_of_glb_meshes_prepares_and_checks_units(tmp_path, monkeypatch):
    monkeypatch.setenv("CADGRASP_HOME", str(tmp_path / "home"))
    d = tmp_path / "mine"
    d.mkdir()
    V, F = _box()
    (d / "box.glb").write_bytes(_glb(*_gltf(V, F)))
    meta = UserMeshSet(d).prepare()["box"]
    assert meta["extent_m"] == pytest.approx([0.04, 0.06, 0.08]) and meta["parts"] == 1
    (d / "mm.glb").write_bytes(_glb(*_gltf(V * 1000.0, F)))
    with pytest.raises(FormatError, match="millimetres"):
        UserMeshSet(d).prepare(["mm"])
