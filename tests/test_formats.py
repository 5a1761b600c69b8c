import json
import struct

import numpy as np
import pytest

from cadgrasp.errors import FormatError
from cadgrasp.examples import BOX_SCENE
from cadgrasp.formats import load_grasps, load_scene, save_grasps, save_scene
from cadgrasp.kinematics import get_hand
from cadgrasp.structures import GraspSet, MeshAsset, PrimitiveAsset, Scene, SceneObject


def _scene_dict():
    return json.loads(BOX_SCENE.read_text())


def _write(tmp_path, obj, name="f.json"):
    p = tmp_path / name
    p.write_text(json.dumps(obj))
    return p


def test_scene_roundtrip(tmp_path, box_scene):
    save_scene(box_scene, tmp_path / "s.json")
    s2 = load_scene(tmp_path / "s.json")
    assert s2.object_names() == box_scene.object_names()
    np.testing.assert_allclose(s2.objects[0].position, box_scene.objects[0].position)
    assert s2.objects[0].asset == box_scene.objects[0].asset


def test_mesh_scene_resolves_paths_relative_to_the_file(tmp_path):
    (tmp_path / "meshes").mkdir()
    tetra = "v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\nv 0 0 0.01\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
    (tmp_path / "meshes" / "a.obj").write_text(tetra)
    d = _scene_dict()
    d["objects"][0]["asset"] = {"type": "mesh", "files": ["meshes/a.obj"], "id": "test/a"}
    s = load_scene(_write(tmp_path, d))
    assert isinstance(s.objects[0].asset, MeshAsset)
    assert s.objects[0].asset.files[0] == str((tmp_path / "meshes" / "a.obj").resolve())
    save_scene(s, tmp_path / "again.json")
    assert json.loads((tmp_path / "again.json").read_text())["objects"][0]["asset"]["files"] == ["meshes/a.obj"]


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("objects"), "missing field 'objects'"),
        (lambda d: d.update(format="other"), "'format' must be"),
        (lambda d: d.update(version=99), "version 99 is not supported"),
        (lambda d: d["objects"][0]["asset"].update(size=[25, 25, 50]), "millimetres"),
        (lambda d: d["objects"][0]["pose"].update(position=[0, 0, 50.0]), "millimetres"),
        (lambda d: d["objects"][0]["pose"].update(quat_wxyz=[1, 1, 0, 0]), "unit quaternion"),
        (lambda d: d["objects"][0]["pose"].update(position=[0, float("nan"), 0]), "NaN"),
        (lambda d: d["objects"][0]["asset"].update(type="torus"), "unknown asset type"),
        (lambda d: d["objects"][0]["asset"].update(size=[0.1]), "box takes 3 numbers"),
        (lambda d: d["objects"][0]["asset"].update(type="mesh", files=["nope.obj"]), "does not exist"),
        (lambda d: d["table"].update(z=0.1), "z = 0"),
        (lambda d: d["objects"].append(dict(d["objects"][0])), "duplicate object name"),
    ],
)
def test_bad_scenes_fail_with_the_field_and_fix(tmp_path, edit, message):
    d = _scene_dict()
    edit(d)
    with pytest.raises(FormatError, match=message):
        load_scene(_write(tmp_path, d))


def test_corrupt_scene_file(tmp_path):
    p = tmp_path / "s.json"
    p.write_text('{"format": "cadgrasp.scene", "vers')
    with pytest.raises(FormatError, match="not valid JSON"):
        load_scene(p)
    with pytest.raises(FormatError, match="does not exist"):
        load_scene(tmp_path / "missing.json")


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_grasps_roundtrip(tmp_path, box_grasps, suffix):
    g = box_grasps["leap"]
    save_grasps(g, tmp_path / f"g{suffix}")
    g2 = load_grasps(tmp_path / f"g{suffix}")
    np.testing.assert_allclose(g2.T_table_wrist, g.T_table_wrist, atol=1e-8)
    np.testing.assert_allclose(g2.q, g.q)
    assert g2.target == g.target and g2.hand == "leap"
    np.testing.assert_allclose(g2.score, g.score)


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_an_empty_grasp_set_roundtrips(tmp_path, box_grasps, suffix):
    """A scene that keeps no grasp still writes a loadable file (its target column was once a float array)."""
    g = box_grasps["leap"].subset(np.zeros(0, np.int64))
    save_grasps(g, tmp_path / f"g{suffix}")
    g2 = load_grasps(tmp_path / f"g{suffix}")
    assert len(g2) == 0 and g2.T_table_wrist.shape == (0, 4, 4) and list(g2.target or []) == []


def test_grasp_joints_are_reordered_to_the_hand_order(tmp_path, box_grasps):
    g = box_grasps["leap"]
    rev = tuple(reversed(g.joint_names))
    g_rev = GraspSet("leap", rev, g.T_table_wrist, g.q[:, ::-1].copy(), None, None)
    save_grasps(g_rev, tmp_path / "g.npz")
    np.testing.assert_allclose(load_grasps(tmp_path / "g.npz").q, g.q)


def _grasp_dict(box_grasps):
    g = box_grasps["leap"]
    spec = get_hand("leap")
    return {
        "format": "cadgrasp.grasps",
        "version": 1,
        "hand": "leap",
        "grasps": [{"T_table_wrist": g.T_table_wrist[0].tolist(), "joints": spec.q_to_dict(g.q[0])}],
    }


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(hand="shadow"), "unknown hand 'shadow'; available: .*leap"),
        (lambda d: d["grasps"][0]["joints"].update(j0=0.1), "unknown joint .*'j0'"),
        (lambda d: d["grasps"][0]["joints"].pop("if_mcp"), "missing joints"),
        (lambda d: d["grasps"][0]["joints"].update(if_mcp=45.0), "degrees"),
        (lambda d: d["grasps"][0]["joints"].update(if_mcp=float("nan")), "finite number"),
        (lambda d: d["grasps"][0]["T_table_wrist"][0].__setitem__(0, 2.0), "not orthonormal"),
        (lambda d: d["grasps"][0]["T_table_wrist"][0].__setitem__(3, 120.0), "millimetres"),
        (lambda d: d["grasps"][0]["T_table_wrist"][1].__setitem__(3, float("nan")), "NaN"),
        (lambda d: d["grasps"][0].pop("T_table_wrist"), "missing field 'T_table_wrist'"),
        (lambda d: d.update(version=0), "version 0 is not supported"),
    ],
)
def test_bad_grasps_fail_with_the_field_and_fix(tmp_path, box_grasps, edit, message):
    d = _grasp_dict(box_grasps)
    edit(d)
    with pytest.raises(FormatError, match=message):
        load_grasps(_write(tmp_path, d))


def test_corrupt_npz(tmp_path):
    p = tmp_path / "g.npz"
    p.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(FormatError, match="corrupt"):
        load_grasps(p)


def test_saving_is_atomic(tmp_path, box_grasps, monkeypatch):
    import cadgrasp.atomic as io_mod

    target = tmp_path / "g.json"
    save_grasps(box_grasps["leap"], target)
    before = target.read_text()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(io_mod.os, "replace", boom)
    with pytest.raises(OSError):
        save_grasps(box_grasps["leap"], target)
    assert target.read_text() == before  # the old file survives intact
    assert [p.name for p in tmp_path.iterdir()] == ["g.json"]  # no temp files left


def test_scene_object_defaults():
    s = Scene([SceneObject("a", PrimitiveAsset("sphere", (0.03,)), np.zeros(3), np.array([1.0, 0, 0, 0]))])
    assert s.objects[0].mass == 0.1 and s.objects[0].friction == 1.0


def test_grasp_extras_roundtrip_and_validation(tmp_path):
    g = load_grasps("examples/box_grasps.json")
    n = len(g)
    g.extras = {"success": np.ones(n, bool), "reason": np.array(["ok"] * n), "depth_m": np.full(n, 0.001)}
    for suffix in (".npz", ".json"):
        save_grasps(g, tmp_path / f"g{suffix}")
        h = load_grasps(tmp_path / f"g{suffix}")
        assert set(h.extras) == set(g.extras)
        assert h.extras["success"].dtype == bool and h.extras["reason"][0] == "ok"
        np.testing.assert_allclose(h.extras["depth_m"], 0.001)
    g.extras = {"depth_m": np.full(n + 1, 0.001)}
    with pytest.raises(FormatError, match="extras.depth_m"):
        save_grasps(g, tmp_path / "bad.npz")
    g.extras = {"depth_m": np.full(n, np.nan)}
    with pytest.raises(FormatError, match="NaN"):
        save_grasps(g, tmp_path / "bad.npz")


def _tetra_obj():
    return "v 0 0 0\nv 0.03 0 0\nv 0 0.03 0\nv 0 0 0.03\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("e.obj", b"", "empty file"),
        ("e.stl", b"", "empty file"),
        ("c.obj", _tetra_obj()[:-4].encode(), "truncated"),  # cut inside the last face
        ("i.obj", _tetra_obj().replace("f 2 3 4", "f 2 3 9").encode(), "only 4 vertices"),
        ("p.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
        ("n.obj", b"# nothing\n", "no vertices and no faces"),
        ("b.stl", b"\0" * 80 + struct.pack("<I", 12) + b"\0" * (50 * 5 + 20), "truncated binary STL"),
        ("a.stl", b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n", "truncated ascii STL"),
        (
            "t.ply",
            b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
            b"element face 4\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n"
            b"3 0 2 1\n3 0 1 3\n",
            "truncated PLY: the header declares 4 face records, the file ends after 2",
        ),
    ],
)
def test_mesh_readers_name_truncated_and_empty_files(tmp_path, name, content, message):
    from cadgrasp.formats.meshes import read_mesh

    (tmp_path / name).write_bytes(content)
    with pytest.raises(FormatError, match=message):
        read_mesh(tmp_path / name)


def test_mesh_checks_open_surfaces_and_hulls(tmp_path):
    from cadgrasp.formats.meshes import boundary_edges, convex_hull, ends_mid_line, mesh_volume, read_mesh

    (tmp_path / "t.obj").write_text(_tetra_obj())
    V, F = read_mesh(tmp_path / "t.obj")
    assert boundary_edges(V, F) == 0 and boundary_edges(V, F[:-1]) == 3
    # duplicated positions (texture seams) are welded, not holes
    V2 = np.concatenate([V, V[:1]])
    F2 = F.copy()
    F2[0, 0] = len(V)
    assert boundary_edges(V2, F2) == 0
    Vh, Fh = convex_hull(np.concatenate([V, [[0.005, 0.005, 0.005]]]))
    assert mesh_volume(Vh, Fh) == pytest.approx(0.03**3 / 6) and len(Vh) == 4
    assert not ends_mid_line(tmp_path / "t.obj")
    (tmp_path / "u.obj").write_text(_tetra_obj().rstrip("\n"))
    assert ends_mid_line(tmp_path / "u.obj")


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o002])
def test_written_files_follow_the_umask(tmp_path, box_scene, umask):
    import os

    old = os.umask(umask)
    try:
        save_scene(box_scene, tmp_path / "s.json")
        (tmp_path / "plain").write_text("x")
    finally:
        os.umask(old)
    mode = (tmp_path / "s.json").stat().st_mode & 0o777
    assert mode == 0o666 & ~umask == (tmp_path / "plain").stat().st_mode & 0o777


def test_user_mesh_reference_roundtrip_and_validation(tmp_path):
    sha = "ab" * 32
    d = _scene_dict()
    d["objects"][0]["asset"] = {"type": "mesh", "set": "user", "id": "mug", "sha256": sha, "base_scale": 0.01}
    s = load_scene(_write(tmp_path, d))
    a = s.objects[0].asset
    assert a.files == () and a.sha256 == sha and a.asset_id == "user/mug" and a.base_scale == 0.01
    save_scene(s, tmp_path / "again.json")
    assert json.loads((tmp_path / "again.json").read_text())["objects"][0]["asset"] == d["objects"][0]["asset"]
    d["objects"][0]["asset"]["sha256"] = "/home/me/.cache/x.obj"
    with pytest.raises(FormatError, match="64 hex digits"):
        load_scene(_write(tmp_path, d))
    del d["objects"][0]["asset"]["sha256"]
    with pytest.raises(FormatError, match="missing field 'sha256'"):
        load_scene(_write(tmp_path, d))
    # an old scene file with an absolute path into a prepared cache still loads
    (tmp_path / "parts.obj").write_text(_tetra_obj())
    d["objects"][0]["asset"] = {"type": "mesh", "files": [str(tmp_path / "parts.obj")], "id": "old/a"}
    assert load_scene(_write(tmp_path, d, "old.json")).objects[0].asset.files == (str(tmp_path / "parts.obj"),)
