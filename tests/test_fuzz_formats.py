"""Fuzzed file readers: every reader either returns valid data or raises one of cadgrasp's own errors.

Each case starts from a valid file written by the format's own writer and breaks it: truncated, bytes
flipped, random bytes, empty, a JSON value replaced by one of another type (NaN included) or deleted, an
npz array deleted, NaN-filled, reshaped, emptied or replaced by strings.
"""

import io
import json
import math
import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cadgrasp.data.render import RenderConfig
from cadgrasp.errors import CadGraspError, FormatError
from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
from cadgrasp.formats._io import read_json, read_npz
from cadgrasp.formats.graspness import FORMAT as GRASPNESS_FORMAT
from cadgrasp.formats.graspness import GraspnessLabel, load_graspness, save_graspness
from cadgrasp.formats.grasps import load_grasps, save_grasps
from cadgrasp.formats.ibs import load_ibs, save_ibs
from cadgrasp.formats.manifest import (
    load_job_config,
    load_job_manifest,
    new_manifest,
    save_job_config,
    save_job_manifest,
)
from cadgrasp.formats.meshes import read_mesh, read_obj_groups, read_ply, read_stl, write_obj
from cadgrasp.formats.scene import load_scene, save_scene
from cadgrasp.formats.views import load_view, save_view
from cadgrasp.structures import DepthView, SparseIBS

# derandomize: CI runs the same examples every time, so a failure is reproducible and never flaky. To explore
# new examples, run this file with derandomize=False and a larger max_examples, and add what it finds as a
# regression test (as test_an_infinite_npz_version_is_a_format_error).
FUZZ = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

# --- valid files, written by the formats' own writers ------------------------------------------------------


def _box_mesh() -> tuple[np.ndarray, np.ndarray]:
    V = np.array([[x, y, z] for x in (0, 0.03) for y in (0, 0.02) for z in (0, 0.01)], dtype=float)
    F = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6], [0, 2, 6]]
        + [[0, 6, 4], [1, 5, 7], [1, 7, 3]]
    )
    return V, F


def _stl_binary(V, F) -> bytes:
    out = bytearray(b"\0" * 80 + struct.pack("<I", len(F)))
    for f in F:
        out += struct.pack("<3f", 0, 0, 0) + struct.pack("<9f", *V[f].ravel()) + b"\0\0"
    return bytes(out)


def _stl_ascii(V, F) -> bytes:
    lines = ["solid box"]
    for f in F:
        lines += ["facet normal 0 0 0", "outer loop", *[f"vertex {x} {y} {z}" for x, y, z in V[f]], "endloop"]
        lines.append("endfacet")
    return ("\n".join([*lines, "endsolid box"]) + "\n").encode()


def _ply(V, F, binary: bool) -> bytes:
    fmt = "binary_little_endian" if binary else "ascii"
    head = (
        f"ply\nformat {fmt} 1.0\nelement vertex {len(V)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    if binary:
        body = b"".join(struct.pack("<3f", *v) for v in V) + b"".join(struct.pack("<B3i", 3, *f) for f in F)
    else:
        body = (
            "\n".join(" ".join(map(str, v)) for v in V) + "\n" + "\n".join(f"3 {a} {b} {c}" for a, b, c in F)
        ).encode()
    return head + body + b"\n"


def _view() -> DepthView:
    depth = np.full((6, 8), 0.6, np.float32)
    depth[0, 0] = 0.0
    seg = np.zeros((6, 8), np.int16)
    seg[2:4, 2:5] = 1
    K = np.array([[50.0, 0, 3.5], [0, 50.0, 2.5], [0, 0, 1]])
    return DepthView(depth, K, np.eye(4), seg, "scene_0000", 3, "mujoco", False)


def _ibs_items() -> list[SparseIBS]:
    rng = np.random.default_rng(0)
    return [
        SparseIBS(
            T_table_ibs=np.eye(4),
            resolution=8,
            extent_m=0.2,
            occupancy=np.sort(rng.choice(512, 20, replace=False)),
            other=np.sort(rng.choice(512, 5, replace=False)),
            thumb=np.sort(rng.choice(512, 3, replace=False)),
            grasp_index=i,
            target="box",
            scene="scene_0000",
        )
        for i in range(3)
    ]


def _graspness() -> GraspnessLabel:
    o = np.zeros((6, 8), bool)
    o[2:4, 2:5] = True
    g = np.where(o, 0.5, 0.0).astype(np.float32)
    return GraspnessLabel(g, o, 10, 0, scene="scene_0000", view="view_0003.npz")


@pytest.fixture(scope="module")
def valid(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("valid")
    out = {}
    scene = load_scene(BOX_SCENE)
    save_scene(scene, d / "scene.json")
    grasps = load_grasps(BOX_GRASPS["leap"])
    for ext in ("json", "npz"):
        save_grasps(grasps, d / f"grasps.{ext}")
    save_view(_view(), d / "view_0003.npz")
    save_ibs(d / "ibs.npz", _ibs_items(), np.ones((2, 3), bool), ["view_0000.npz", "view_0001.npz"])
    save_graspness(d / "graspness.npz", _graspness())
    V, F = _box_mesh()
    write_obj(d / "mesh.obj", [(V, F), (V + 0.1, F)], ["a", "b"])
    (d / "mesh_bin.stl").write_bytes(_stl_binary(V, F))
    (d / "mesh_ascii.stl").write_bytes(_stl_ascii(V, F))
    (d / "mesh_ascii.ply").write_bytes(_ply(V, F, binary=False))
    (d / "mesh_bin.ply").write_bytes(_ply(V, F, binary=True))
    render = RenderConfig()
    save_job_config(d / "config.json", "render", 2, render)
    man = new_manifest("render", 2, render, "test")
    man["scenes"]["box"] = {"status": "done", "inputs": {"box.json": "0" * 64}, "outputs": {}}
    save_job_manifest(d / "manifest.json", man)
    for p in d.iterdir():
        out[p.name] = p
    return out


def _check_scene(p):
    s = load_scene(p)
    assert all(np.all(np.isfinite(o.position)) for o in s.objects)


def _check_grasps(p):
    g = load_grasps(p)
    assert np.all(np.isfinite(g.T_table_wrist)) and np.all(np.isfinite(g.q))


def _check_view(p):
    v = load_view(p)
    assert v.depth.ndim == 2 and np.all(np.isfinite(v.depth))


def _check_ibs(p):
    items, vis, views = load_ibs(p)
    for it in items:
        assert it.occupancy.max(initial=0) < it.resolution**3
    assert vis is None or vis.shape == (len(views), len(items))


def _check_graspness(p):
    g = load_graspness(p)
    assert np.all(np.isfinite(g.graspness)) and g.graspness.shape == g.objectness.shape


def _check_mesh(p):
    V, F = read_mesh(p)
    assert np.all(np.isfinite(V)) and F.min() >= 0 and F.max() < len(V)
    if p.suffix == ".obj":
        assert read_obj_groups(p)
    if p.suffix == ".ply":
        V2, _ = read_ply(p)
        assert np.all(np.isfinite(V2))
    if p.suffix == ".stl":
        read_stl(p)


def _check_job_config(p):
    assert isinstance(load_job_config(p, RenderConfig), RenderConfig)


def _check_manifest(p):
    m = load_job_manifest(p, "render")
    assert isinstance(m["scenes"], dict)


READERS = {
    "scene.json": _check_scene,
    "config.json": _check_job_config,
    "manifest.json": _check_manifest,
    "grasps.json": _check_grasps,
    "grasps.npz": _check_grasps,
    "view_0003.npz": _check_view,
    "ibs.npz": _check_ibs,
    "graspness.npz": _check_graspness,
    "mesh.obj": _check_mesh,
    "mesh_bin.stl": _check_mesh,
    "mesh_ascii.stl": _check_mesh,
    "mesh_ascii.ply": _check_mesh,
    "mesh_bin.ply": _check_mesh,
}
NPZ = [k for k in READERS if k.endswith(".npz")]
JSON = [k for k in READERS if k.endswith(".json")]


def _only_own_errors(check, path: Path) -> None:
    """The reader succeeds (its output then passes ``check``) or raises a CadGraspError; anything else fails."""
    try:
        check(path)
    except CadGraspError as exc:
        assert str(exc)  # a message, not a bare class


def test_an_infinite_npz_version_is_a_format_error(valid, tmp_path):
    """Regression: hypothesis found ``int(inf)``'s OverflowError escaping ``read_npz``."""
    with np.load(valid["grasps.npz"]) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["version"] = np.array(np.inf)
    np.savez(tmp_path / "g.npz", **arrays)
    with pytest.raises(FormatError):
        load_grasps(tmp_path / "g.npz")


def test_valid_files_read(valid):
    for name, check in READERS.items():
        check(valid[name])


# --- byte-level damage, every format -----------------------------------------------------------------------


@FUZZ
@given(name=st.sampled_from(sorted(READERS)), data=st.data())
def test_damaged_bytes(valid, tmp_path, name, data):
    raw = valid[name].read_bytes()
    kind = data.draw(st.sampled_from(["truncate", "flip", "random", "empty", "append"]))
    if kind == "truncate":
        new = raw[: data.draw(st.integers(0, len(raw) - 1))]
    elif kind == "flip":
        pos = data.draw(st.lists(st.integers(0, len(raw) - 1), min_size=1, max_size=8))
        b = bytearray(raw)
        for i in pos:
            b[i] = data.draw(st.integers(0, 255))
        new = bytes(b)
    elif kind == "random":
        new = data.draw(st.binary(min_size=1, max_size=512))
    elif kind == "empty":
        new = b""
    else:
        new = raw + data.draw(st.binary(min_size=1, max_size=64))
    p = tmp_path / name
    p.write_bytes(new)
    _only_own_errors(READERS[name], p)


# --- JSON values of the wrong type, NaN, deleted fields ----------------------------------------------------

JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=3),
    max_leaves=8,
)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, (*prefix, i))


@FUZZ
@given(name=st.sampled_from(JSON), data=st.data())
def test_json_wrong_values(valid, tmp_path, name, data):
    obj = json.loads(valid[name].read_text())
    paths = [p for p in _paths(obj) if p]
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(paths))
        parent = obj
        try:
            for k in path[:-1]:
                parent = parent[k]
            if data.draw(st.booleans()) and isinstance(parent, dict):
                del parent[path[-1]]
            else:
                parent[path[-1]] = data.draw(JSON_VALUES)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier edit removed or replaced this path
    p = tmp_path / name
    p.write_text(json.dumps(obj))  # json writes NaN / Infinity, which Python's reader accepts
    _only_own_errors(READERS[name], p)


def test_json_helpers_reject_non_objects(tmp_path):
    for text in ("[1, 2]", "3", '"x"', "null", "{", "\xff\xfe"):
        p = tmp_path / "x.json"
        p.write_bytes(text.encode("latin-1"))
        with pytest.raises(CadGraspError):
            read_json(p, "test")
    with pytest.raises(CadGraspError):
        read_json(tmp_path / "missing.json", "test")


# --- npz arrays deleted, NaN-filled, reshaped, emptied, of the wrong dtype ---------------------------------


def _mutate_array(a: np.ndarray, how: str, data) -> np.ndarray | None:
    if how == "delete":
        return None
    if how == "nan":
        return np.full(a.shape, np.nan)
    if how == "inf":
        return np.full(a.shape, -np.inf)
    if how == "strings":
        return np.full(a.shape, "x")
    if how == "empty":
        return np.zeros((0,) * max(a.ndim, 1), a.dtype if a.dtype.kind != "U" else float)
    if how == "scalar":
        return np.array(data.draw(st.integers(-5, 10**6)))
    if how == "reshape":
        return a.reshape(-1) if a.ndim != 1 else a.reshape(1, -1)
    if how == "extra_dim":
        return a[None]
    if how == "ints":
        return np.asarray(data.draw(st.lists(st.integers(-(2**31), 2**31 - 1), min_size=1, max_size=6)))
    raise AssertionError(how)


HOWS = ["delete", "nan", "inf", "strings", "empty", "scalar", "reshape", "extra_dim", "ints"]


@FUZZ
@given(name=st.sampled_from(NPZ), data=st.data())
def test_npz_wrong_arrays(valid, tmp_path, name, data):
    with np.load(valid[name], allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    keys = sorted(arrays)
    for _ in range(data.draw(st.integers(1, 3))):
        key = data.draw(st.sampled_from(keys))
        if key not in arrays:
            continue
        new = _mutate_array(arrays[key], data.draw(st.sampled_from(HOWS)), data)
        if new is None:
            del arrays[key]
        else:
            arrays[key] = new
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    p = tmp_path / name
    p.write_bytes(buf.getvalue())
    _only_own_errors(READERS[name], p)


def test_npz_with_pickled_objects_is_refused(valid, tmp_path):
    """Object arrays need pickle, which cadgrasp never loads: the reader says so instead of executing it."""
    with np.load(valid["graspness.npz"], allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["graspness"] = np.array([{"a": 1}, None], dtype=object)
    p = tmp_path / "graspness.npz"
    np.savez(p, **arrays)
    with pytest.raises(CadGraspError, match="cannot read as .npz"):
        load_graspness(p)
    with pytest.raises(CadGraspError):
        read_npz(tmp_path / "missing.npz", "x", GRASPNESS_FORMAT, (1,))
    p.write_bytes(zipfile.ZipFile.__doc__.encode() if zipfile.ZipFile.__doc__ else b"PK\x03\x04")
    with pytest.raises(CadGraspError):
        load_graspness(p)


# --- text meshes: lines with missing, extra or non-numeric tokens ------------------------------------------


@FUZZ
@given(name=st.sampled_from(["mesh.obj", "mesh_ascii.stl", "mesh_ascii.ply"]), data=st.data())
def test_text_mesh_lines(valid, tmp_path, name, data):
    lines = valid[name].read_text().splitlines()
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(lines) - 1))
        tokens = lines[i].split()
        edit = data.draw(st.sampled_from(["drop_token", "nan", "text", "huge_index", "delete_line"]))
        if edit == "drop_token" and tokens:
            tokens.pop(data.draw(st.integers(0, len(tokens) - 1)))
        elif edit == "nan" and tokens:
            tokens[data.draw(st.integers(0, len(tokens) - 1))] = data.draw(st.sampled_from(["nan", "inf", "-inf"]))
        elif edit == "text" and tokens:
            tokens[data.draw(st.integers(0, len(tokens) - 1))] = data.draw(st.text(min_size=1, max_size=5))
        elif edit == "huge_index" and tokens:
            tokens[-1] = str(data.draw(st.integers(-(10**9), 10**9)))
        elif edit == "delete_line":
            tokens = []
        lines[i] = " ".join(tokens)
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    _only_own_errors(READERS[name], p)


def test_missing_mesh_files_are_format_errors(tmp_path):
    for reader, suffix in ((read_mesh, ".obj"), (read_obj_groups, ".obj"), (read_stl, ".stl"), (read_ply, ".ply")):
        with pytest.raises(CadGraspError, match="does not exist"):
            reader(tmp_path / f"missing{suffix}")


# --- the asset cache's manifest ----------------------------------------------------------------------------


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(content=st.binary(max_size=64) | JSON_VALUES.map(lambda v: json.dumps(v).encode()))
def test_asset_manifest_any_bytes_means_not_fetched(tmp_path, monkeypatch, content):
    from cadgrasp.assets.fetcher import MANIFEST_FILE, asset_dir, is_fetched
    from cadgrasp.assets.manifest import ASSETS

    monkeypatch.setenv("CADGRASP_HOME", str(tmp_path))
    name = sorted(ASSETS)[0]
    d = asset_dir(name)
    d.mkdir(parents=True, exist_ok=True)
    (d / MANIFEST_FILE).write_bytes(content)
    assert is_fetched(name) is False


def test_nan_floats_survive_json_roundtrip_only_as_errors(valid, tmp_path):
    """A NaN score in a grasp file is an error naming the field, not a silently NaN score."""
    obj = json.loads(valid["grasps.json"].read_text())
    obj["grasps"][0]["score"] = math.nan
    for g in obj["grasps"]:
        g.setdefault("score", 0.5)
    p = tmp_path / "grasps.json"
    p.write_text(json.dumps(obj))
    with pytest.raises(CadGraspError, match=r"grasps\[0\]\.score"):
        load_grasps(p)
