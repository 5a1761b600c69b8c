import shutil
import struct

import numpy as np
import pytest

from cadgrasp.errors import CadGraspError, ConfigError, FormatError, UnknownNameError
from cadgrasp.formats import load_scene, save_scene
from cadgrasp.formats.meshes import convex_hull_volume, mesh_volume, read_mesh, read_obj_groups, read_ply, write_obj
from cadgrasp.objects import get_object_set, mesh_parts, resolve_mesh_asset, split_of, user_meshes
from cadgrasp.objects.user_meshes import PrepareConfig, UserMeshSet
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


def test_random_urdfs_index_built_on_a_fresh_cache_leaves_unreadable_meshes_out(tmp_path):
    # a fresh cache builds the index from the files: object 168's NaN vertices must exclude it, not stop the set
    from cadgrasp.objects.random_urdfs import _build_index

    urdf = '<robot><link><visual><geometry><mesh filename="{0}.obj" scale="0.015 0.015 0.015"/></geometry>'
    urdf += "</visual></link></robot>"
    box = "".join(f"v {x} {y} {z}\n" for x in (0, 4) for y in (0, 3) for z in (0, 2)) + "o convex_0\nf 1 4 5\nf 4 8 5\n"
    for oid, text in (("000", box), ("168", "o convex_0\nv nan nan nan\nv 0 0 1\nv 0 1 0\nf 1 2 3\n")):
        (tmp_path / oid).mkdir()
        (tmp_path / oid / f"{oid}.obj").write_text(text)
        (tmp_path / oid / f"{oid}.urdf").write_text(urdf.format(oid))
    index = _build_index(tmp_path)["objects"]
    assert index["000"]["excluded"] is None and index["000"]["extent_m"] == pytest.approx([0.06, 0.045, 0.03])
    assert index["168"]["excluded"] == "NaN vertices"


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


def _box(half=(0.02, 0.03, 0.04)):
    V, F = _cube(1.0)
    return V * np.asarray(half), F


def _stl_bytes(V, F):
    data = b"\0" * 80 + struct.pack("<I", len(F))
    for t in V[F].astype(np.float32):
        data += struct.pack("<3f", 0, 0, 0) + t.tobytes() + b"\0\0"
    return data


@pytest.fixture
def home(tmp_path, monkeypatch):
    """A private cache (CADGRASP_HOME) so that tests see exactly what they prepare."""
    h = tmp_path / "home"
    monkeypatch.setenv("CADGRASP_HOME", str(h))
    return h


def _uv_sphere(r, rings=10, segments=16):
    """A closed UV sphere (outward faces): vertex 0 the south pole, then rings, the north pole last."""
    V = [[0.0, 0.0, -r]]
    for i in range(1, rings):
        th = np.pi * i / rings
        V += [[r * np.sin(th) * np.cos(2 * np.pi * j / segments), r * np.sin(th) * np.sin(2 * np.pi * j / segments),
               -r * np.cos(th)] for j in range(segments)]  # fmt: skip
    V.append([0.0, 0.0, r])
    top = len(V) - 1
    ring = lambda i, j: 1 + (i - 1) * segments + j % segments  # noqa: E731
    F = [[0, ring(1, j + 1), ring(1, j)] for j in range(segments)]
    for i in range(1, rings - 1):
        for j in range(segments):
            F += [[ring(i, j), ring(i, j + 1), ring(i + 1, j + 1)], [ring(i, j), ring(i + 1, j + 1), ring(i + 1, j)]]
    F += [[top, ring(rings - 1, j), ring(rings - 1, j + 1)] for j in range(segments)]
    return np.array(V), np.array(F)


def _folder(root, n, name="meshes"):
    d = root / name
    d.mkdir()
    for k in range(n):
        write_obj(d / f"box{k:02d}.obj", [_box((0.02 + 0.001 * k, 0.03, 0.04))])
    return d


def test_user_folder_uses_every_mesh_and_splits_follow_content(tmp_path, home):
    d = _folder(tmp_path, 12)
    s = UserMeshSet(d)
    assert s.ids(None) == s.all_ids() and len(s.all_ids()) == 12  # no split asked: all meshes
    train, test = set(s.ids("train")), set(s.ids("test"))
    assert not train & test and train | test == set(s.all_ids())
    # independent of the folder's name and stable as the set grows
    renamed = tmp_path / "other name"
    shutil.copytree(d, renamed)
    write_obj(renamed / "extra.obj", [_box((0.05, 0.03, 0.04))])
    s2 = UserMeshSet(renamed)
    assert set(s2.ids("test")) - {"extra"} == test and set(s2.ids("train")) - {"extra"} == train
    assert get_object_set("primitives").default_split == "train" and s.default_split == "all"


def test_a_density_refused_for_too_few_objects_names_the_fix(tmp_path, home):
    from cadgrasp.data.generate import GenerateConfig, generate_scenes

    assert GenerateConfig().split is None
    small = _folder(tmp_path, 3, "small")
    with pytest.raises(CadGraspError, match="--density loose"):
        generate_scenes(tmp_path / "out", "dense", str(small), 1)
    big = _folder(tmp_path, 12, "big")
    with pytest.raises(CadGraspError, match="--split all"):
        generate_scenes(tmp_path / "out2", "dense", str(big), 1, split="test")
    assert not (home / "objects").exists()  # refused before any preparation


def test_prepare_checks_every_file_first_and_names_each_problem(tmp_path, home):
    d = tmp_path / "bad"
    d.mkdir()
    write_obj(d / "good.obj", [_box()])
    write_obj(d / "cm.obj", [_box((2.0, 3.0, 4.0))])  # a 8 cm box in centimetres
    write_obj(d / "mm.obj", [_box((20.0, 30.0, 40.0))])
    text = (d / "good.obj").read_text()
    (d / "cut.obj").write_text(text[: text.rindex("f ") + 4])  # cut inside the last face
    (d / "empty.stl").write_bytes(b"")
    with pytest.raises(FormatError) as err:
        UserMeshSet(d).prepare()
    msg = str(err.value)
    assert "5 of 5" not in msg and "4 of 5 meshes" in msg
    assert "cm.obj" in msg and "centimetres" in msg and "by 0.01 " in msg
    assert "mm.obj" in msg and "millimetres" in msg and "by 0.001 " in msg
    assert "cut.obj" in msg and "truncated" in msg
    assert "empty.stl" in msg and "empty file" in msg
    assert not (home / "objects").exists()  # nothing prepared before every file passed
    # a file cut between whole faces reads as an open surface ending mid-line: truncated, not "open"
    lines = text.rstrip("\n").split("\n")
    (d / "cut.obj").write_text("\n".join(lines[:-2]))
    with pytest.raises(FormatError, match="truncated"):
        UserMeshSet(d).prepare(["cut"])
    # the unit factor the message gives works
    s = UserMeshSet(d, PrepareConfig(unit_scale=0.01))
    meta = s.prepare(["cm"])["cm"]
    assert meta["unit_scale"] == 0.01 and meta["extent_m"] == pytest.approx([0.04, 0.06, 0.08])
    assert s.asset("cm").base_scale == 0.01


def test_prepare_caches_by_content_under_cadgrasp_home_not_the_folder(tmp_path, home, monkeypatch):
    d = tmp_path / "mine"
    d.mkdir()
    write_obj(d / "box.obj", [_box()])
    (d / "box.mtl").write_text("newmtl m\nKd 1 0 0\n")  # a material file is ignored
    V, F = _box((0.03, 0.03, 0.05))
    (d / "tall.stl").write_bytes(_stl_bytes(V, F))
    Vs, Fs = _uv_sphere(0.03)
    write_obj(d / "open.obj", [(Vs, Fs[1:])])  # one small triangle missing at a pole: a hole, not watertight
    before = sorted(p.name for p in d.iterdir())
    calls = []
    s = UserMeshSet(d)
    metas = s.prepare(progress=lambda n, total, note: calls.append((n, total, note)))
    assert [c[:2] for c in calls] == [(0, 3), (1, 3), (2, 3), (3, 3)]
    assert sorted(p.name for p in d.iterdir()) == before  # nothing written inside the user's folder
    for m in metas.values():
        assert (home / "objects" / "user" / m["sha256"] / "parts.obj").is_file()
        assert (home / "objects" / "user" / m["sha256"] / "meta.json").is_file()
    assert metas["box"]["method"] == "whole" and metas["box"]["hull_ratio"] == pytest.approx(1.0)
    assert metas["box"]["parts"] == 1 and metas["box"]["watertight"]
    # the hole is filled and the closed sphere is its own hull
    assert metas["open"]["method"] == "whole" and not metas["open"]["watertight"]
    assert metas["open"]["repair"] == {"holes_filled": 1, "openings": 0, "remeshed": False}
    assert "open surface" in metas["open"]["warnings"][0] and "repaired" in metas["open"]["warnings"][0]
    assert len(mesh_parts(s.asset("tall"))) == 1
    assert abs(mesh_volume(*mesh_parts(s.asset("tall"))[0])) == pytest.approx(0.06 * 0.06 * 0.1, rel=1e-6)
    # second prepare, even of a copy under another name: a cache hit, nothing prepared again
    copy = tmp_path / "copy"
    copy.mkdir()
    shutil.copy(d / "box.obj", copy / "renamed.obj")

    def boom(*a, **k):
        raise AssertionError("prepared again")

    monkeypatch.setattr(user_meshes, "prepare_checked", boom)
    calls.clear()
    again = UserMeshSet(copy).prepare(progress=lambda n, total, note: calls.append((n, total, note)))
    assert again["renamed"]["sha256"] == metas["box"]["sha256"] and calls == [(1, 1, "1 cached, 0 to prepare")]
    # other decomposition settings are another cache key: prepared again
    with pytest.raises(AssertionError, match="prepared again"):
        UserMeshSet(copy, PrepareConfig(max_parts=3)).prepare()


def test_non_convex_mesh_over_its_time_budget_falls_back_to_its_hull(tmp_path, home):
    d = tmp_path / "L"
    d.mkdir()
    write_obj(d / "ell.obj", [_l_prism()])
    over = UserMeshSet(d, PrepareConfig(time_budget_s=0.01)).prepare()["ell"]
    assert over["method"] == "hull_fallback" and "time budget" in over["fallback_reason"] and over["parts"] == 1
    assert over["hull_ratio"] == pytest.approx(0.0039 / 0.00515, rel=1e-3)
    with pytest.raises(CadGraspError, match="does not exist"):
        UserMeshSet(tmp_path / "missing")
    with pytest.raises(ConfigError, match="max_parts"):
        PrepareConfig(max_parts=0)


@pytest.mark.long
def test_non_convex_mesh_is_decomposed_by_coacd_within_the_part_cap(tmp_path, home):
    """About 20 s on 2 shared cores (CoACD on an L-shaped prism)."""
    pytest.importorskip("coacd")
    d = tmp_path / "L"
    d.mkdir()
    write_obj(d / "ell.obj", [_l_prism()])
    meta = UserMeshSet(d, PrepareConfig(max_parts=4)).prepare()["ell"]
    assert meta["method"] == "coacd" and 2 <= meta["parts"] <= 4
    parts = mesh_parts(UserMeshSet(d, PrepareConfig(max_parts=4)).asset("ell"))
    assert len(parts) == meta["parts"]
    assert sum(abs(mesh_volume(V, F)) for V, F in parts) == pytest.approx(abs(mesh_volume(*_l_prism())), rel=0.1)


def test_moved_scene_folder_still_loads_and_builds_a_model(tmp_path, home):
    import mujoco

    d = _folder(tmp_path, 2)
    s = UserMeshSet(d)
    scene = Scene(
        [
            SceneObject(oid, s.asset(oid), np.array([0.1 * k, 0, 0.05]), np.array([1.0, 0, 0, 0]))
            for k, oid in enumerate(s.all_ids())
        ]
    )
    save_scene(scene, tmp_path / "scenes" / "s.json")
    text = (tmp_path / "scenes" / "s.json").read_text()
    assert str(home) not in text and '"set": "user"' in text and s.sha256("box00") in text
    shutil.move(tmp_path / "scenes", tmp_path / "moved")
    loaded = load_scene(tmp_path / "moved" / "s.json")
    assert loaded.objects[0].asset.files == () and loaded.objects[0].asset.sha256 == s.sha256("box00")
    mjs = mujoco.MjSpec()
    add_table(mjs, loaded, 1, 1, [0.02, 1.0])
    add_objects(mjs, loaded, 1, 1, [0.02, 1.0])
    m = mjs.compile()
    assert [int((m.geom_bodyid == b).sum()) for b in object_bodies(m, loaded)] == [1, 1]
    # on another machine (empty cache) the error says how to prepare the objects again
    shutil.rmtree(home)
    other = load_scene(tmp_path / "moved" / "s.json")  # loading needs nothing
    with pytest.raises(FormatError, match="--objects <mesh folder>"):
        resolve_mesh_asset(other.objects[0].asset)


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


def test_a_lone_centimetre_mesh_is_named_for_its_units_and_unit_scale_on_the_command_line_fixes_it(tmp_path, home):
    import json

    from cadgrasp.cli.main import main

    d = tmp_path / "cm"
    d.mkdir()
    write_obj(d / "mug.obj", [_box((2.0, 3.0, 4.0))])  # an 8 cm box written in centimetres
    out = tmp_path / "out"
    # the file's own problem comes first, not the set's size
    assert main(["scenes", "generate", str(out), "--objects", str(d), "--density", "loose", "--count", "1"]) == 2
    assert not (home / "objects").exists()  # checked, nothing prepared
    args = ["scenes", "generate", str(out), "--objects", str(d), "--density", "loose", "--count", "2"]
    assert main([*args, "--unit-scale", "0.01", "--json"]) == 0  # one mesh: loose scenes of one object
    scenes = [load_scene(out / f"loose_0000{i}.json") for i in range(2)]
    assert all(len(s.objects) == 1 for s in scenes)
    cfg = json.loads((out / "generate-loose.config.json").read_text())["config"]
    assert cfg["unit_scale"] == 0.01  # recorded with the job
    assert (
        main(["scenes", "generate", str(out), "--objects", "primitives", "--unit-scale", "0.01", "--count", "1"]) == 2
    )
