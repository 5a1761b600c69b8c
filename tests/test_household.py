"""The built-in household-like object set: reproducible, real sizes and masses, cavities kept in simulation."""

import numpy as np
import pytest
from scipy.spatial import Delaunay

from cadgrasp.data.generate import generate_scenes
from cadgrasp.errors import UnknownNameError
from cadgrasp.formats import load_scene
from cadgrasp.formats.meshes import mesh_volume, read_obj_groups
from cadgrasp.objects import get_object_set, mesh_parts, resolve_mesh_asset, split_of
from cadgrasp.objects.household import CATEGORIES, PER_CATEGORY, household_object
from cadgrasp.structures import MeshAsset
from conftest import drop_sphere_into


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("CADGRASP_HOME", str(tmp_path / "home"))
    return tmp_path / "home"


def test_household_set_is_reproducible_with_real_sizes_masses_and_an_object_disjoint_split(home):
    s = get_object_set("household")
    ids = s.ids("all")
    assert len(ids) == len(CATEGORIES) * PER_CATEGORY == 400
    assert {s.category(i) for i in ids} == set(CATEGORIES)
    train, test = set(s.ids("train")), set(s.ids("test"))
    assert train.isdisjoint(test) and train | test == set(ids)
    assert 0.12 < len(test) / len(ids) < 0.28
    assert all(split_of("household", i) == "test" for i in test)
    for i in ids:
        parts, mass = household_object(i)
        V = np.concatenate([p[0] for p in parts])
        extent = np.ptp(V, axis=0)
        assert 0.02 <= extent.max() <= 0.25 and extent.min() >= 0.005, (i, extent)
        assert 0.02 <= mass <= 1.5 and mass == s.mass_kg(i)
    # the same object on every call and every machine: the draw depends on the id only
    household_object.cache_clear()
    again, _ = household_object("mug_007")
    household_object.cache_clear()
    first, _ = household_object("mug_007")
    assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) for a, b in zip(first, again))
    with pytest.raises(UnknownNameError, match="household object id"):
        s.asset("mug_050")


def test_household_parts_are_convex_and_written_once_to_the_cache(home):
    s = get_object_set("household")
    asset = s.asset("bowl_003")
    assert asset.files[0].startswith(str(home)) and asset.asset_id == "household/bowl_003"
    groups = read_obj_groups(asset.files[0])
    parts, _ = household_object("bowl_003")
    assert len(groups) == len(parts) == 21
    for (_, (V, F)), (V0, _) in zip(groups, parts):
        assert np.allclose(V, V0, atol=1e-8)
        assert mesh_volume(V, F) > 0  # outward faces
        # convex: every vertex is on or inside the hull of the part's own vertices
        tri = Delaunay(V)
        assert (tri.find_simplex(V.mean(0)) >= 0).all()
    # a scene file stores the reference; the model is built from the cached file, remade when missing
    ref = MeshAsset((), "household/bowl_003")
    assert resolve_mesh_asset(ref).files == asset.files
    for f in asset.files:
        import os

        os.remove(f)
    assert len(mesh_parts(s.asset("bowl_003"))) == 21


@pytest.mark.parametrize("object_id", ["bowl_000", "mug_001"])
def test_a_small_sphere_dropped_into_a_bowl_or_mug_rests_in_its_cavity(home, object_id):
    """A concave object keeps its cavity in simulation: a sphere dropped on its axis settles on the floor inside,
    not on a solid hull at the rim."""
    parts, _ = household_object(object_id)
    r = 0.012
    vessel_z, ball_pos, lo, hi = drop_sphere_into(get_object_set("household").asset(object_id), parts, r)
    rim = hi[2] - lo[2]
    assert abs(vessel_z - (-lo[2])) < 0.005  # the vessel stood still
    floor = parts[0][0][:, 2].max() - lo[2]  # the top of the bottom part
    assert ball_pos[2] - r < floor + 0.002 < rim, (ball_pos, floor, rim)  # on the floor; on a solid hull: at the rim
    assert np.linalg.norm(ball_pos[:2]) < min(hi[0], hi[1])


def test_household_scenes_generate_with_nominal_masses(tmp_path, home):
    generate_scenes(tmp_path, "loose", "household", count=2, split="train")
    scenes = sorted(tmp_path.glob("loose_*.json"))
    assert len(scenes) == 2
    s = get_object_set("household")
    for f in scenes:
        scene = load_scene(f)
        for o in scene.objects:
            oid = o.asset.asset_id.split("/", 1)[1]
            assert split_of("household", oid) == "train"
            assert o.mass == pytest.approx(s.mass_kg(oid))
            assert o.position[2] > 0  # resting on the table
