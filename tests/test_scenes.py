import json

import numpy as np
import pytest

from cadgrasp.data.generate import generate_scenes
from cadgrasp.errors import CadGraspError
from cadgrasp.formats import load_scene
from cadgrasp.objects import get_object_set
from cadgrasp.scenes.generate import DENSITIES, generate_scene
from cadgrasp.scenes.validate import scene_report


@pytest.fixture(scope="module")
def scenes():
    out = {}
    for set_name in ("primitives", "random_urdfs"):
        s = get_object_set(set_name)
        for density in DENSITIES:
            out[set_name, density] = [generate_scene(s, density, seed) for seed in (11, 12)]
    return out


@pytest.mark.slow
def test_object_counts_follow_the_density(scenes):
    for (_, density), lst in scenes.items():
        lo, hi = DENSITIES[density]
        for sc in lst:
            assert lo <= len(sc.objects) <= hi, (density, len(sc.objects))


def test_same_seed_same_scene_other_seed_other_scene():
    s = get_object_set("primitives")
    a, b, c = generate_scene(s, "dense", 5), generate_scene(s, "dense", 5), generate_scene(s, "dense", 6)
    assert [o.name for o in a.objects] == [o.name for o in b.objects]
    for oa, ob in zip(a.objects, b.objects):
        np.testing.assert_array_equal(oa.position, ob.position)
        np.testing.assert_array_equal(oa.quat_wxyz, ob.quat_wxyz)
    assert [o.name for o in a.objects] != [o.name for o in c.objects] or not np.allclose(
        a.objects[0].position, c.objects[0].position
    )


def test_settled_objects_rest_on_the_table_or_each_other(scenes):
    for key, lst in scenes.items():
        for sc in lst:
            for r in scene_report(sc):
                assert r["table_distance_m"] > -0.002, (key, r)  # nothing below the table
                assert r["penetration_m"] < 0.003, (key, r)  # no deep interpenetration
                assert r["supports"], (key, r)  # nothing floating
            assert all(np.linalg.norm(o.position[:2]) < 0.35 for o in sc.objects)


def test_split_objects_only(scenes):
    s = get_object_set("primitives")
    test_ids = set(s.ids("test"))
    for sc in scenes["primitives", "dense"]:
        assert not set(sc.meta["object_ids"]) & test_ids  # train scenes never use test objects
    sc = generate_scene(s, "loose", 3, split="test")
    assert set(sc.meta["object_ids"]) <= test_ids
    r = get_object_set("random_urdfs")
    for sc in scenes["random_urdfs", "dense"] + scenes["random_urdfs", "random"]:
        assert set(sc.meta["object_ids"]) <= set(r.ids("train"))
        assert [f"random_urdfs_{i}" for i in sc.meta["object_ids"]] == [o.name for o in sc.objects]


def test_batch_is_resumable_and_identical_to_an_uninterrupted_run(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    generate_scenes(a, "random", "primitives", 2, seed=3)
    m = generate_scenes(a, "random", "primitives", 3, seed=3)  # resumed and extended
    assert (m["generated"], m["skipped"]) == (1, 2)
    generate_scenes(b, "random", "primitives", 3, seed=3)
    for k in range(3):
        fa, fb = a / f"random_{k:05d}.json", b / f"random_{k:05d}.json"
        assert fa.read_text() == fb.read_text()
    manifest = json.loads((a / "generate-random.manifest.json").read_text())
    assert manifest["format"] == "cadgrasp.job" and manifest["job"] == "generate-random"
    assert manifest["summary"]["n_scenes"] == 3 and set(manifest["scenes"]) == {f"random_{k:05d}" for k in range(3)}
    assert not list(a.glob("*.tmp")) and not list(a.glob(".*"))
    assert load_scene(a / "random_00001.json").meta["density"] == "random"
    with pytest.raises(CadGraspError, match="other settings .*differing: seed"):
        generate_scenes(a, "random", "primitives", 3, seed=4)


def test_bad_requests_fail_clearly(tmp_path):
    with pytest.raises(CadGraspError, match="unknown density"):
        generate_scene(get_object_set("primitives"), "cluttered", 0)
    with pytest.raises(CadGraspError, match="count"):
        generate_scenes(tmp_path, "dense", "primitives", 0)
    with pytest.raises(CadGraspError, match="GenerateConfig.split"):
        generate_scenes(tmp_path, "dense", "primitives", 1, split="validation")
