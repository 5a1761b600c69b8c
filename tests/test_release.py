"""Retraining stage 1 and shipping only what beats the shipped weights (``cadgrasp.bench.release``,
``scripts/train_stage1.py``), with the ``ci`` preset on a tiny box dataset."""

import pytest
import torch

from cadgrasp.bench import release as rel
from cadgrasp.bench.release import ReleaseConfig, beats, data_version, release
from cadgrasp.models.pretrained import default_weights_dir, read_model_config
from cadgrasp.stage1 import LearnedStage1
from cadgrasp.threads import torch_threads
from conftest import labelled_box_folder

FAST = {"n_seeds": 32, "ibs_points": 4000, "max_train_ibs": 50, "threads": 1}


def test_beats_needs_a_better_average_and_no_metric_much_worse():
    assert beats({"a": 0.5, "b": 0.5}, {"a": 0.4, "b": 0.5}, 0.01)[0]
    ok, why = beats({"a": 0.6, "b": 0.48}, {"a": 0.4, "b": 0.5}, 0.01)
    assert not ok and "worse on b" in why
    assert not beats({"a": 0.5}, {"a": 0.5}, 0.01)[0]  # a tie does not replace the shipped weights
    assert not beats({"a": None}, {"a": 0.5}, 0.01)[0]


@pytest.fixture(scope="module")
def folds(tmp_path_factory, turned_box_grasps):
    """Two folders of the box scene (the same scene: the mechanics only) with views, graspness and IBS labels."""
    out = [labelled_box_folder(tmp_path_factory.mktemp(name), turned_box_grasps) for name in ("train", "val")]
    return out


@pytest.mark.slow
def test_a_ci_release_trains_measures_and_ships_only_what_wins(folds, tmp_path, monkeypatch):
    train_dir, val_dir = folds
    shipped_before = {
        k: (default_weights_dir(k) / "model.safetensors").read_bytes() for k in rel.GROUPS["ibs"]["kinds"]
    }
    cfg = ReleaseConfig(preset="ci", init="none", bench=FAST, lr={"ibs": 5e-4})
    with torch_threads(1):
        report = release(train_dir, val_dir, tmp_path / "runs", cfg, ship_to=tmp_path / "ship")
    assert (tmp_path / "runs" / "release.json").is_file()
    assert report["data"]["scenes"] == 1 and report["data"]["views"] == 2 and len(report["data"]["sha256"]) == 16
    assert report["data"] == data_version(train_dir)
    for task in ("scene_wrist", "ibs"):
        t = report["tasks"][task]
        assert t["steps"] > 0 and t["cpu_hours"] > 0
        assert set(t["validation_new"][str(val_dir)]) == set(rel.GROUPS[task]["metrics"])
        # the untrained ci networks do not beat the shipped ones: nothing is shipped, the package is untouched
        assert t["ship"] is False and t["shipped_to"] == [] and t["why"]
    assert not (tmp_path / "ship").exists()
    first = {t: report["tasks"][t]["cpu_hours"] for t in ("scene_wrist", "ibs")}
    assert read_model_config(tmp_path / "runs" / "ibs")["extra"]["train"]["lr"] == 5e-4  # a task's own lr
    assert shipped_before == {k: (default_weights_dir(k) / "model.safetensors").read_bytes() for k in shipped_before}

    # a group that wins is shipped with its card, and the shipped pair loads as a stage 1
    monkeypatch.setattr(rel, "beats", lambda new, old, tol: (True, "forced by the test"))
    with torch_threads(1):
        # resumed (no retraining), measured on two folders
        report = release(train_dir, [val_dir, train_dir], tmp_path / "runs", cfg, ship_to=tmp_path / "ship")
    assert all(report["tasks"][t]["ship"] for t in ("scene_wrist", "ibs"))
    assert all(report["tasks"][t]["cpu_hours"] >= first[t] for t in first)  # the run's cost over both calls
    for kind in ("scene_net", "wrist_diffusion", "ibs_diffusion"):
        card = (tmp_path / "ship" / kind / "MODEL_CARD.md").read_text()
        assert "forced by the test" in card and "CPU-hours" in card and report["data"]["sha256"] in card
        assert card.count("| metric | these weights |") == 2  # a table per validation folder
        assert read_model_config(tmp_path / "ship" / kind)["extra"]["release"]["steps"] > 0
    ship = tmp_path / "ship"
    recorded = read_model_config(ship / "wrist_diffusion")["extra"]["data"]["scene_weights"]
    assert recorded == str((ship / "scene_net").resolve())  # into the package it records "scene_net"
    st = LearnedStage1.from_pretrained(ship / "scene_net", ship / "wrist_diffusion", ship / "ibs_diffusion")
    assert st.scene_net.config.width == 4 and next(st.ibs.parameters()).dtype == torch.float32


def test_a_cpu_release_starts_from_both_shipped_halves(tmp_path):
    """``init = shipped``: the joint model a cpu ``scene_wrist`` fine-tune starts from holds the shipped scene network
    (its height head included) and the shipped wrist diffusion, tensor for tensor, and the overrides give the preset's
    model their configs."""
    from cadgrasp.models.scene_net import SceneNet
    from cadgrasp.models.scene_wrist import SceneWristModel
    from cadgrasp.models.wrist_diffusion import WristDiffusion
    from cadgrasp.training.trainer import resolve_preset

    folder, overrides = rel._init_for("scene_wrist", "cpu", "shipped", tmp_path)
    joint = SceneWristModel.from_pretrained(folder)
    scene = SceneNet.from_pretrained(default_weights_dir("scene_net"))
    wrist = WristDiffusion.from_pretrained(default_weights_dir("wrist_diffusion"))
    for half, shipped in ((joint.scene, scene), (joint.wrist, wrist)):
        ref = shipped.state_dict()
        assert all(torch.equal(ref[k], v) for k, v in half.state_dict().items())
    assert joint.config.scene.height_head and not joint.config.scene.freeze_backbone
    model_cfg, data_cfg, _ = resolve_preset(rel.get_task("scene_wrist"), "cpu", overrides=overrides)
    assert model_cfg == joint.config and data_cfg.init_scene is None
    assert rel._init_for("scene_wrist", "ci", "shipped", tmp_path) == (None, {})  # other sizes: the preset's start
    assert rel._init_for("ibs", "cpu", "shipped", tmp_path)[0] == "ibs_diffusion"
    assert rel._init_for("ibs", "cpu", "none", tmp_path) == (None, {})
