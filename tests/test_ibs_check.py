"""Synthesis's IBS force-closure filter (cadgrasp.data.ibs_check): what it drops, and that filtering a folder
made without it writes what a run with it writes."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cadgrasp.data.ibs_check import IBSCheckConfig, IBSChecker
from cadgrasp.data.ibs_filter import filter_dataset
from cadgrasp.data.synth import TIMING_KEYS, SynthRequest, synthesize_dataset
from cadgrasp.errors import CadGraspError
from cadgrasp.formats import load_grasps, load_scene, save_scene
from cadgrasp.ibs.ranking import FCConfig
from cadgrasp.structures import PrimitiveAsset, Scene, SceneObject
from conftest import assert_same_grasps, tiny_synth_request

TEST = Path(__file__).parents[1] / "data" / "test"

# a narrow friction cone (mu 0.5: 26.6 degrees) so that the filter bites on the tiny run's box and can grasps
NARROW = IBSCheckConfig(fc=FCConfig(mu=0.5))
TINY = tiny_synth_request(grasps_per_object=3, batch=4, ibs_check=NARROW)


def _folder(root: Path, box_scene: Scene) -> Path:
    root.mkdir(parents=True)
    save_scene(box_scene, root / "box_a.json")
    can = SceneObject(
        "can", PrimitiveAsset("cylinder", (0.025, 0.05)), np.array([0.0, 0, 0.05]), np.array([1.0, 0, 0, 0])
    )
    save_scene(Scene([can], name="can"), root / "two_b.json")
    return root


def _files(root: Path) -> dict:
    out = {}
    for f in sorted((root / "grasps").glob("*.npz")):
        g = load_grasps(f)
        out[f.name] = [
            g.T_table_wrist,
            g.q,
            g.point,
            g.target,
            {k: np.asarray(v).tolist() for k, v in g.extras.items()},
        ]
    return out


def _scene_stats(root: Path) -> dict:
    scenes = json.loads((root / "grasps" / "manifest.json").read_text())["scenes"]
    return {
        s: {k: v for k, v in e["stats"].items() if k not in TIMING_KEYS} | {"outputs": e["outputs"]}
        for s, e in scenes.items()
    }


@pytest.mark.slow
def test_filtering_a_folder_made_without_the_filter_writes_what_a_run_with_it_writes(tmp_path, box_scene):
    a, b = _folder(tmp_path / "a", box_scene), _folder(tmp_path / "b", box_scene)
    plain = synthesize_dataset(a, replace(TINY, ibs_check=replace(NARROW, require=False)))
    before = sum(len(load_grasps(f)) for f in (a / "grasps").glob("*.npz"))
    assert plain["kept"] == before > 0 and plain["ibs_rejected"] == 0
    out = filter_dataset(a, NARROW)
    with_filter = synthesize_dataset(b, TINY)
    assert out["before"] == before and out["after"] == with_filter["kept"]
    assert out["ibs_rejected"] == with_filter["ibs_rejected"] > 0  # the narrow cone dropped some
    assert_same_grasps(_files(a), _files(b))
    assert _scene_stats(a) == _scene_stats(b)
    ma, mb = (json.loads((r / "grasps" / "manifest.json").read_text()) for r in (a, b))
    assert ma["config_sha256"] == mb["config_sha256"] and ma["config"] == mb["config"]
    assert all(
        np.all(np.asarray(load_grasps(f).extras["ibs_fc_score"]) >= np.cos(np.arctan(0.5)))
        for f in (b / "grasps").glob("*.npz")
    )
    # the filtered folder resumes under the request with the filter, and is not filtered twice
    assert synthesize_dataset(a, TINY)["scenes_skipped"] == 2
    with pytest.raises(CadGraspError, match="already"):
        filter_dataset(a, NARROW)


@pytest.mark.slow
def test_committed_test_grasps_pass_and_a_hand_that_leaves_does_not():
    scene = load_scene(TEST / "loose_00000.json")
    g = load_grasps(TEST / "grasps" / "loose_00000.npz").subset([0, 1])
    checker = IBSChecker(scene, g.hand)
    q, ok = checker.scores(g)
    assert ok.all()
    np.testing.assert_allclose(q, g.extras["ibs_fc_score"], rtol=0, atol=1e-9)  # the stored score, recomputed
    g.T_table_wrist[:, 2, 3] += 0.04  # 4 cm up: the fingers leave the object, the IBS has no contacts
    q_up, ok_up = checker.scores(g)
    assert not ok_up.any() and np.all(q_up < np.cos(np.arctan(1.0)))


def test_synth_flags_turn_the_filter_off_and_keep_it_on_by_default(tmp_path):
    from cadgrasp.cli.main import build_parser
    from cadgrasp.cli.synth import request_from_args

    for argv, on in ((["synth", str(tmp_path)], True), (["synth", str(tmp_path), "--no-ibs-check"], False)):
        args = build_parser(argv).parse_args(argv)
        req = request_from_args(args)
        assert req.ibs_check.require is on and req.ibs_check.fc == FCConfig()
    assert SynthRequest().ibs_check.require  # the dataset default
