"""A hand that is not built in runs every command end to end, through the CLI entry point in-process.

``leap_copy`` is LEAP's spec under another name (its own spec object, registered with a factory), so every
command must look the hand up in the registry instead of a fixed leap/allegro choice. Each command is its
own test, in pipeline order, sharing one dataset folder with a single box scene.
"""

import dataclasses
import json
import shutil

import numpy as np
import pytest

from cadgrasp.cli.main import main
from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
from cadgrasp.formats.grasps import load_grasps, save_grasps
from cadgrasp.kinematics import get_hand, list_hands, register_hand

HAND = "leap_copy"


def _leap_copy():
    return dataclasses.replace(get_hand("leap"), name=HAND, description="LEAP under another name (test)")


@pytest.fixture(scope="module", autouse=True)
def third_hand():
    register_hand(HAND, _leap_copy, overwrite=True)
    assert HAND in list_hands() and get_hand(HAND) is not get_hand("leap")
    return get_hand(HAND)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    d = tmp_path_factory.mktemp("third_hand")
    shutil.copy(BOX_SCENE, d / "scene_0000.json")
    return d


def _run(capsys, argv: list[str]) -> tuple[int, dict | list | None]:
    capsys.readouterr()
    rc = main(argv)
    out = capsys.readouterr().out
    try:
        return rc, json.loads(out)
    except json.JSONDecodeError:
        return rc, None


def test_hands_check(capsys):
    rc, rep = _run(capsys, ["hands", "check", "--hand", HAND, "--fk-samples", "8", "--json"])
    assert rc == 0, rep
    assert rep["hand"] == HAND and rep["ok"] and rep["num_joints"] == 16


def test_eval_a_grasp_file_of_the_hand(capsys, tmp_path):
    g = load_grasps(BOX_GRASPS["leap"])
    save_grasps(dataclasses.replace(g, hand=HAND), tmp_path / "grasps.json")
    assert load_grasps(tmp_path / "grasps.json").hand == HAND
    rc, rep = _run(capsys, ["eval", "--scene", str(BOX_SCENE), "--grasps", str(tmp_path / "grasps.json"), "--json"])
    assert rc == 0, rep
    assert rep["hand"] == HAND
    assert rep["success_rate"] == 1.0  # the designed firm LEAP grasp of the box lifts it with the copy too
    rc_leap, rep_leap = _run(capsys, ["eval", "--scene", str(BOX_SCENE), "--grasps", str(BOX_GRASPS["leap"]), "--json"])
    assert rc_leap == 0 and rep_leap["hand"] == "leap"
    assert rep["records"] == rep_leap["records"]  # same spec, same physics, same verdicts and heights


@pytest.mark.slow
def test_synth_on_a_box(capsys, dataset):
    argv = ["synth", str(dataset), "--hand", HAND, "--preset", "quick", "--grasps-per-object", "2"]
    rc, rep = _run(capsys, [*argv, "--iterations", "30", "--no-graspness", "--json"])
    assert rc == 0, rep
    g = load_grasps(dataset / "grasps" / "scene_0000.npz")
    assert g.hand == HAND and g.q.shape[1] == 16 and np.all(np.isfinite(g.T_table_wrist))


@pytest.mark.slow  # after test_synth_on_a_box, whose grasps it labels
def test_render_then_ibs(capsys, dataset):
    if not (dataset / "grasps" / "scene_0000.npz").is_file():
        pytest.fail("needs the grasps of test_synth_on_a_box, which failed")
    if len(load_grasps(dataset / "grasps" / "scene_0000.npz")) == 0:
        pytest.fail("synth kept no grasp of the box for the third hand; the IBS step has nothing to label")
    rc, _ = _run(capsys, ["scenes", "render", str(dataset), "--views", "1", "--size", "160x120", "--json"])
    assert rc == 0
    rc, rep = _run(capsys, ["ibs", str(dataset), "--views", "all", "--resolution", "20", "--json"])
    assert rc == 0, rep
    assert (dataset / "ibs" / "scene_0000.npz").is_file()


@pytest.mark.slow
def test_bench_oracle(capsys, dataset):
    if not (dataset / "ibs" / "scene_0000.npz").is_file():
        pytest.fail("needs the IBS labels of test_render_then_ibs, which failed")
    argv = ["bench", "oracle", str(dataset), "--hand", HAND, "--particles", "2", "--iterations", "10"]
    rc, rep = _run(capsys, [*argv, "--max-grasps", "2", "--no-ablations", "--no-recovery", "--invalid-ibs", "--json"])
    assert rc == 0, rep
    # two grasps of one box: their IBS may fail the force-closure filter at this coarse grid, so
    # --invalid-ibs keeps them; the point is that stage 2 and the evaluator run the third hand
    assert json.dumps(rep).count(HAND) >= 1
