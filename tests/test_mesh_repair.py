"""Open meshes are repaired, never replaced by a hull: holes filled, openings remeshed and decomposed."""

import numpy as np
import pytest

from cadgrasp.formats.meshes import boundary_edges, mesh_volume, write_obj
from cadgrasp.objects import mesh_parts
from cadgrasp.objects.mesh_repair import boundary_loops, fill_small_holes
from cadgrasp.objects.user_meshes import PrepareConfig, UserMeshSet
from conftest import drop_sphere_into
from test_objects import _uv_sphere  # noqa: E402  (tests/ is on the path)


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("CADGRASP_HOME", str(tmp_path / "home"))
    return tmp_path / "home"


def _bowl_sheet(r=0.06, rings=10, segments=32):
    """An open hemispherical sheet (no thickness) of radius r [m], its rim at z = 0 and its bottom at z = -r,
    faces towards the outside of the sphere: a bowl modelled as one surface."""
    V = [[0.0, 0.0, -r]]
    for i in range(1, rings + 1):
        th = np.pi / 2 * i / rings
        V += [[r * np.sin(th) * np.cos(2 * np.pi * j / segments), r * np.sin(th) * np.sin(2 * np.pi * j / segments),
               -r * np.cos(th)] for j in range(segments)]  # fmt: skip
    ring = lambda i, j: 1 + (i - 1) * segments + j % segments  # noqa: E731
    F = [[0, ring(1, j + 1), ring(1, j)] for j in range(segments)]
    for i in range(1, rings):
        for j in range(segments):
            F += [[ring(i, j), ring(i, j + 1), ring(i + 1, j + 1)], [ring(i, j), ring(i + 1, j + 1), ring(i + 1, j)]]
    return np.array(V), np.array(F)


def test_small_holes_are_filled_and_openings_left_open():
    V, F = _uv_sphere(0.03)
    closed_volume = mesh_volume(V, F)
    holed = F[[k for k in range(len(F)) if k not in (0, 40, 41)]]  # a pole triangle and a quad of the side
    assert boundary_edges(V, holed) > 0
    loops = boundary_loops(holed)
    assert loops is not None and sorted(len(lp) for lp in loops) == [3, 4]
    fill = fill_small_holes(V, holed)
    assert fill.simple and fill.filled == 2 and fill.left_open == 0
    assert boundary_edges(fill.V, fill.F) == 0
    assert mesh_volume(fill.V, fill.F) == pytest.approx(closed_volume, rel=0.01)  # oriented like the mesh
    # a bowl's rim is an opening of the shape, not a hole: filling it would give the bowl a lid
    bowl = fill_small_holes(*_bowl_sheet())
    assert bowl.simple and bowl.filled == 0 and bowl.left_open == 1
    # a boundary vertex shared by two loops is no simple boundary: left for the remesh
    two = np.array([[0, 1, 2], [0, 3, 4]])
    Vt = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0.0]])
    assert boundary_loops(two) is None and not fill_small_holes(Vt, two).simple


def test_an_open_bowl_whose_remesh_is_over_budget_falls_back_with_a_warning(tmp_path, home):
    d = tmp_path / "bowls"
    d.mkdir()
    write_obj(d / "bowl.obj", [_bowl_sheet()])
    meta = UserMeshSet(d, PrepareConfig(time_budget_s=0.01)).prepare()["bowl"]
    assert meta["repair"] == {"holes_filled": 0, "openings": 1, "remeshed": True}
    assert meta["method"] == "hull_fallback" and "time budget" in meta["fallback_reason"]
    assert any("cavities are lost" in w for w in meta["warnings"])
    with pytest.raises(Exception, match="remesh_resolution"):
        PrepareConfig(remesh_resolution=5)


@pytest.mark.long
def test_an_open_bowl_is_remeshed_and_decomposed_and_keeps_its_cavity(tmp_path, home):
    """About a minute on 2 shared cores (CoACD's remesh and decomposition of a 12 cm bowl sheet)."""
    pytest.importorskip("coacd")
    d = tmp_path / "bowls"
    d.mkdir()
    write_obj(d / "bowl.obj", [_bowl_sheet()])
    s = UserMeshSet(d, PrepareConfig(time_budget_s=300.0))
    meta = s.prepare()["bowl"]
    assert meta["method"] == "coacd_remeshed" and meta["parts"] > 1, meta
    _, ball, lo, hi = drop_sphere_into(s.asset("bowl"), mesh_parts(s.asset("bowl")))
    ball_z = ball[2]
    # in the cavity, near its bottom (the sheet's lowest point is 6 cm below the rim); on a hull: above the rim
    assert ball_z < 0.5 * (hi[2] - lo[2]), (ball_z, hi[2] - lo[2])
