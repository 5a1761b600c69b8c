"""``cadgrasp bench models`` on a tiny box dataset: report layout, missing models, determinism, bad input."""

import dataclasses
import json

import pytest

from cadgrasp.bench.models_bench import ModelsBenchConfig, bench_models, pick_views, speed_targets
from cadgrasp.cli.main import main
from cadgrasp.errors import ConfigError, InputError
from cadgrasp.models.ibs_diffusion import IBSDiffusion, IBSDiffusionConfig
from cadgrasp.models.scene_net import SceneNet, SceneNetConfig
from cadgrasp.threads import torch_threads
from cadgrasp.training import get_task, train
from conftest import labelled_box_folder

TIMING = {"scene_net_s_per_view", "wrist_s_per_view", "wrist_sampler", "wrist_steps"}
TIMING |= {"ibs_s_per_item", "ibs_sampler", "ibs_steps"}
METRICS = {"objectness_accuracy", "graspness_spearman", "wrist_recall@1", "wrist_recall@5"}
METRICS |= {"ibs_voxel_iou", "ibs_thumb_contact_f1", "ibs_other_contact_f1"}
FAST = dict(n_seeds=32, ibs_points=4000, max_train_ibs=50, threads=1)


@pytest.fixture(scope="module")
def root(tmp_path_factory, turned_box_grasps):
    return labelled_box_folder(tmp_path_factory.mktemp("bench_models"), turned_box_grasps)


@pytest.fixture(scope="module")
def runs(root, tmp_path_factory):
    """A 2-step ci scene run and a 2-step ci wrist run (the wrist one over its seeded random scene network)."""
    out = tmp_path_factory.mktemp("runs")
    with torch_threads(1):  # tiny tensors on a shared machine: threads only add contention
        train(get_task("scene"), root, "ci", out / "scene", steps=2)
        train(get_task("wrist"), root, "ci", out / "wrist", steps=2)
    return out


def _check_layout(r: dict) -> None:
    assert set(r) == {"config", "device", "metrics", "timing", "n_views", "weights"}
    assert METRICS <= set(r["metrics"])
    for name, m in r["metrics"].items():
        assert {"model", "baseline", "higher_is_better", "baseline_name"} <= set(m), name
        assert m["higher_is_better"] is True
        for v in (m["model"], m["baseline"]):
            assert v is None or 0.0 <= v <= 1.0 or name == "graspness_spearman" and -1.0 <= v <= 1.0
    assert TIMING <= set(r["timing"])
    assert {"device", "cpu", "torch", "torch_threads"} <= set(r["device"])
    assert set(r["weights"]) == {"scene_net", "wrist_diffusion", "ibs_diffusion"}
    json.dumps(r, allow_nan=False)  # plain JSON, no NaN


@pytest.mark.slow
def test_report_with_ci_models_and_a_missing_one(root, runs):
    cfg = ModelsBenchConfig(
        scene_weights=str(runs / "scene"), wrist_weights=str(runs / "wrist"), ibs_weights=None, train=root, **FAST
    )
    r = bench_models(root, cfg)
    _check_layout(r)
    assert r["n_views"] == 2 and r["config"]["in_sample"] is True and r["config"]["n_points"] == 2000
    m = r["metrics"]
    for name in ("objectness_accuracy", "graspness_spearman", "wrist_recall@1", "wrist_recall@5"):
        assert m[name]["model"] is not None and m[name]["baseline"] is not None, name
    # the plane baseline finds the table of a one-box scene
    assert m["objectness_accuracy"]["baseline"] > 0.8
    assert m["wrist_recall@5"]["model"] >= m["wrist_recall@1"]["model"]
    assert m["wrist_recall@1"]["n"] >= 1  # views with a visible ground-truth grasp
    # ci weights are labelled by their preset; the wrist model runs on the random scene net it was trained on
    models = r["config"]["models"]
    assert models["scene_net"]["preset"] == "ci" and "ci" in models["scene_net"]["label"]
    assert "random init" in r["config"]["wrist_scene_net"]
    assert len(r["weights"]["scene_net"]) == 64 and r["weights"]["ibs_diffusion"] is None
    # the missing IBS model: null model, a note, baselines still computed from the training IBS
    for name in ("ibs_voxel_iou", "ibs_thumb_contact_f1", "ibs_other_contact_f1"):
        assert m[name]["model"] is None and "ibs_diffusion" in m[name]["note"]
        assert m[name]["baseline"] is not None and set(m[name]["baselines"]) == {
            "mean_training_ibs",
            "nearest_training_ibs",
        }
    # in-sample, the nearest training IBS by condition is the IBS itself
    assert m["ibs_voxel_iou"]["baselines"]["nearest_training_ibs"] > 0.9
    t = r["timing"]
    assert t["scene_net_s_per_view"] > 0 and t["wrist_s_per_view"] > 0 and t["ibs_s_per_item"] is None
    assert t["wrist_sampler"] == "fast" and t["wrist_steps"] == 4  # the ci wrist preset's fast_steps
    # deterministic: the same settings give the same metrics
    again = bench_models(root, cfg)
    assert again["metrics"] == r["metrics"]
    # the official sampler: the ci preset's 20 ODE steps
    ode = bench_models(root, dataclasses.replace(cfg, wrist_sampler="ode", train=None))
    assert ode["timing"]["wrist_sampler"] == "ode" and ode["timing"]["wrist_steps"] == 20
    assert ode["metrics"]["wrist_recall@1"]["model"] is not None


def test_everything_missing_reports_baselines_only(root, tmp_path):
    # an untrained model saved without a training record is labelled as such
    SceneNet(SceneNetConfig(width=4, depth=2, feature_dim=8)).save_pretrained(tmp_path / "fresh")
    cfg = ModelsBenchConfig(scene_weights=str(tmp_path / "fresh"), wrist_weights=None, ibs_weights=None, **FAST)
    r = bench_models(root, cfg)
    _check_layout(r)
    m = r["metrics"]
    assert m["objectness_accuracy"]["model"] is not None
    assert "no training record" in r["config"]["models"]["scene_net"]["label"]
    assert m["wrist_recall@1"]["model"] is None and "--wrist-weights none" in m["wrist_recall@1"]["note"]
    assert m["wrist_recall@1"]["baseline"] is not None
    # no IBS model and no --train: no baseline either, and the note names the flag
    assert m["ibs_voxel_iou"]["model"] is None and m["ibs_voxel_iou"]["baseline"] is None
    assert "--train" in m["ibs_voxel_iou"]["note"]
    assert r["timing"]["wrist_s_per_view"] is None and r["timing"]["wrist_steps"] is None


@pytest.mark.slow
def test_ibs_model_beside_its_baselines(root, tmp_path):
    # a fresh tiny IBS model whose record names its training data (as the trainer writes it): the default --train
    cfg = IBSDiffusionConfig(base_channels=4, fast_steps=2, sample_steps=3)
    IBSDiffusion(cfg).save_pretrained(tmp_path / "ibs", extra={"data_dir": str(root), "preset": "ci"})
    bench = ModelsBenchConfig(scene_weights=None, wrist_weights=None, ibs_weights=str(tmp_path / "ibs"), **FAST)
    r = bench_models(root, bench)
    _check_layout(r)
    assert r["config"]["train"] == str(root) and r["config"]["in_sample"] is True
    assert len(r["weights"]["ibs_diffusion"]) == 64
    for name in ("ibs_voxel_iou", "ibs_thumb_contact_f1", "ibs_other_contact_f1"):
        m = r["metrics"][name]
        assert m["model"] is not None and m["baseline"] is not None and m["n"] >= 1 and "note" not in m
    t = r["timing"]
    assert t["ibs_s_per_item"] > 0 and t["ibs_sampler"] == "fast" and t["ibs_steps"] == 2
    anc = bench_models(root, dataclasses.replace(bench, ibs_sampler="ancestral", max_views=1))
    assert anc["timing"]["ibs_steps"] == 3 and anc["n_views"] == 1
    # the template sampler (a model with a hand prior): one UNet pass from the template bisector
    IBSDiffusion(dataclasses.replace(cfg, hand_prior="leap")).save_pretrained(
        tmp_path / "prior", extra={"data_dir": str(root), "preset": "ci"}
    )
    tpl = bench_models(root, dataclasses.replace(bench, ibs_weights=str(tmp_path / "prior"), ibs_sampler="template"))
    assert tpl["timing"]["ibs_sampler"] == "template" and tpl["timing"]["ibs_steps"] == 1
    assert tpl["metrics"]["ibs_voxel_iou"]["model"] is not None
    # no record of the training data and no --train: an error naming the flag
    IBSDiffusion(cfg).save_pretrained(tmp_path / "bare")
    with pytest.raises(InputError, match="--train"):
        bench_models(root, dataclasses.replace(bench, ibs_weights=str(tmp_path / "bare")))


def test_cli_json_and_text(root, runs, capsys):
    args = ["bench", "models", str(root), "--scene-weights", str(runs / "scene"), "--wrist-weights", "none"]
    args += ["--ibs-weights", "none", "--n-seeds", "16", "--max-views", "1", "--k", "1,2", "--threads", "1"]
    assert main([*args, "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["n_views"] == 1 and {"wrist_recall@1", "wrist_recall@2"} <= set(r["metrics"])
    assert r["config"]["k"] == [1, 2]
    assert main(args) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].startswith("models benchmark: 1 views of") and "device:" in out
    assert out.index("device:") < out.index("objectness_accuracy")
    assert "baseline" in out and "note (" in out


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--k", "0"], "--k"),
        (["--wrist-sampler", "slow"], "--wrist-sampler"),
        (["--max-views", "0"], "--max-views"),
        (["--scene-weights", "/nonexistent/run"], "no such model folder"),
    ],
)
def test_bad_input_is_one_line_exit_2(root, capsys, argv, fragment):
    assert main(["bench", "models", str(root), "--wrist-weights", "none", "--ibs-weights", "none", *argv]) == 2
    err = capsys.readouterr().err
    assert fragment in err and len(err.strip().splitlines()) == 1


def test_bad_data_folder_and_wrong_kind(root, runs, tmp_path, capsys):
    assert main(["bench", "models", str(tmp_path / "nope")]) == 2
    assert "no such folder" in capsys.readouterr().err
    with pytest.raises(InputError, match="holds a scene_net model, not a wrist_diffusion"):
        bench_models(root, ModelsBenchConfig(scene_weights=None, wrist_weights=str(runs / "scene"), ibs_weights=None))


def test_config_checks_and_helpers():
    with pytest.raises(ConfigError, match="k"):
        ModelsBenchConfig(k=())
    assert ModelsBenchConfig(k=(5, 1, 5)).k == (1, 5)
    assert ModelsBenchConfig(scene_weights="none").scene_weights is None
    assert pick_views(10, None).tolist() == list(range(10))
    assert pick_views(10, 3).tolist() == [0, 4, 9] and pick_views(2, 5).tolist() == [0, 1]


def test_speed_targets_are_the_issues_numbers():
    t = {"scene_net_s_per_view": 0.31, "wrist_s_per_view": 0.5, "ibs_s_per_item": None}
    got = speed_targets(t)
    assert {k: v["target_s"] for k, v in got.items()} == {
        "scene_net_s_per_view": 0.3,
        "wrist_s_per_view": 0.5,
        "ibs_s_per_item": 0.3,
    }
    assert [v["met"] for v in got.values()] == [False, True, None]  # at the number, above it, not measured
