import struct

import numpy as np
import pytest

from cadgrasp.errors import CadGraspError, FormatError, UnknownNameError
from cadgrasp.formats.meshes import convex_hull_volume, mesh_volume, read_mesh, read_obj_groups, read_ply, write_obj
from cadgrasp.objects import get_object_set, mesh_parts, split_of
from cadgrasp.objects.user_meshes import UserMeshSet
from cadgrasp.scenes.mjcf_scene import add_objects, add_table, object_bodies
from cadgrasp.structures import Scene, SceneObject


def _cube(half=0.02, centre=(0, 0, 0)):
    V = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)]) + centre
    F = np.array(
        [
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ]
    )[:, [0, 2, 1]]  # outward
    return V, F


def test_primitives_are_deterministic_and_graspable_sized():
    s = get_object_set("primitives")
    assert len(s.all_ids()) == 1000
    assert s.asset("123") == get_object_set("primitives").asset("123")
    kinds = set()
    for oid in s.all_ids()[:300]:
        a = s.asset(oid)
        kinds.add(a.kind)
        sz = np.asarray(a.size)
        if a.kind in ("box", "ellipsoid", "sphere"):
            longest = 2 * sz.max()
        elif a.kind == "cylinder":
            longest = 2 * sz.max()
        else:  # capsule
            longest = 2 * (sz[0] + sz[1])
        assert 0.03 <= longest <= 0.20
    assert kinds == {"box", "cylinder", "sphere", "capsule", "ellipsoid"}
    with pytest.raises(UnknownNameError):
        s.asset("1000")


def test_splits_are_deterministic_disjoint_and_about_a_fifth():
    s = get_object_set("primitives")
    train, test = set(s.ids("train")), set(s.ids("test"))
    assert not train & test and train | test == set(s.all_ids())
    assert 0.14 < len(test) / 1000 < 0.26
    assert all(split_of("primitives", i) == "test" for i in test)
    with pytest.raises(CadGraspError, match="unknown split"):
        s.ids("val")


def test_random_urdfs_loaded_per_convex_part():
    s = get_object_set("random_urdfs")
    assert "168" not in s.all_ids() and "NaN" in s.excluded()["168"]
    assert len(s.all_ids()) >= 990
    a = s.asset("000")
    assert a.base_scale == pytest.approx(0.015) and a.split_groups
    parts = mesh_parts(a)
    assert len(parts) == len(read_obj_groups(a.files[0])) == 5
    # each part is (nearly) convex: volume close to its own hull
    for V, F in parts:
        assert abs(mesh_volume(V, F)) / convex_hull_volume(V, F) > 0.97
    # the union of parts is much smaller than one hull of everything
    allV = np.concatenate([V for V, _ in parts])
    allF = np.concatenate([F + sum(len(v) for v, _ in parts[:k]) for k, (_, F) in enumerate(parts)])
    assert sum(abs(mesh_volume(V, F)) for V, F in parts) < 0.95 * convex_hull_volume(allV, allF)
    with pytest.raises(UnknownNameError, match="excluded"):
        s.asset("168")


def test_random_urdfs_cap_parts_and_mujoco_geoms_per_part():
    s = get_object_set("random_urdfs")
    many = max(s.all_ids(), key=lambda i: s.index[i]["parts"])
    assert s.index[many]["parts"] > 16
    assert len(mesh_parts(s.asset(many))) == 16
    import mujoco

    scene = Scene([SceneObject("o", s.asset("000"), np.zeros(3), np.array([1.0, 0, 0, 0]))])
    mjs = mujoco.MjSpec()
    add_table(mjs, scene, 1, 1, [0.02, 1.0])
    add_objects(mjs, scene, 1, 1, [0.02, 1.0])
    m = mjs.compile()
    b = object_bodies(m, scene)[0]
    assert int((m.geom_bodyid == b).sum()) == 5
    # inertia from uniform density, not the URDF's placeholder (1, 1, 1)
    assert np.all(m.body_inertia[b] < 1e-2)


def test_mesh_readers_roundtrip(tmp_path):
    V, F = _cube()
    write_obj(tmp_path / "c.obj", [(V, F), (V + 0.1, F)])
    groups = read_obj_groups(tmp_path / "c.obj")
    assert len(groups) == 2 and np.allclose(groups[1][1][0], V + 0.1)
    assert mesh_volume(*read_mesh(tmp_path / "c.obj")) == pytest.approx(2 * 0.04**3)
    # binary STL
    tri = V[F].astype(np.float32)
    data = b"\0" * 80 + struct.pack("<I", len(F))
    for t in tri:
        data += struct.pack("<3f", 0, 0, 0) + t.tobytes() + b"\0\0"
    (tmp_path / "c.stl").write_bytes(data)
    assert mesh_volume(*read_mesh(tmp_path / "c.stl")) == pytest.approx(0.04**3, rel=1e-5)
    # ascii PLY
    lines = [
        "ply",
        "format ascii 1.0",
        f"element vertex {len(V)}",
        "property float x",
        "property float y",
        "property float z",
        f"element face {len(F)}",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    lines += [f"{x} {y} {z}" for x, y, z in V] + [f"3 {a} {b} {c}" for a, b, c in F]
    (tmp_path / "c.ply").write_text("\n".join(lines) + "\n")
    V2, F2 = read_ply(tmp_path / "c.ply")
    assert mesh_volume(V2, F2) == pytest.approx(0.04**3, rel=1e-5)
    with pytest.raises(FormatError, match="unsupported mesh format"):
        read_mesh(tmp_path / "c.dae")


def test_user_meshes_convex_millimetres_and_decomposition(tmp_path):
    V, F = _cube()
    write_obj(tmp_path / "cube.obj", [(V, F)])
    s = UserMeshSet(tmp_path)
    a = s.asset("cube")
    assert len(mesh_parts(a)) == 1  # convex: used as is
    assert (tmp_path / ".cadgrasp_convex" / "cube.json").is_file()
    mm = tmp_path / "mm"
    mm.mkdir()
    write_obj(mm / "cube_mm.obj", [(V * 1000, F)])
    with pytest.raises(FormatError, match="millimetres"):
        UserMeshSet(mm).asset("cube_mm")
    L = tmp_path / "L"
    L.mkdir()
    write_obj(L / "ell.obj", [_l_prism()])
    pytest.importorskip("coacd")
    parts = mesh_parts(UserMeshSet(L).asset("ell"))
    assert len(parts) >= 2
    assert sum(abs(mesh_volume(V, F)) for V, F in parts) == pytest.approx(abs(mesh_volume(*_l_prism())), rel=0.1)
    with pytest.raises(CadGraspError, match="does not exist"):
        UserMeshSet(tmp_path / "missing")


def _l_prism():
    """A closed L-shaped prism (8 x 8 x 3 cm, arms 3 cm wide): clearly not convex."""
    poly = [(0, 0), (0.08, 0), (0.08, 0.03), (0.03, 0.03), (0.03, 0.08), (0, 0.08)]
    n = len(poly)
    V = np.array([[x, y, 0.0] for x, y in poly] + [[x, y, 0.03] for x, y in poly])
    bottom = [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]]
    F = [[a, c, b] for a, b, c in bottom] + [[a + n, b + n, c + n] for a, b, c in bottom]
    for i in range(n):
        j = (i + 1) % n
        F += [[i, j, j + n], [i, j + n, i + n]]
    return V, np.array(F)


def test_unknown_object_set_lists_the_choices():
    with pytest.raises(UnknownNameError, match="primitives"):
        get_object_set("ycb")
