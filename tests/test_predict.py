"""`CADGrasp` (cadgrasp.predict) and `cadgrasp predict`: a rendered view of the bundled held-out scene, small
settings (256 seeds, 2 wrist poses, 10 optimizer iterations), the shipped default weights."""

import dataclasses
import json

import numpy as np
import pytest
from PIL import Image

from cadgrasp.camera import CameraSpec, save_camera_json, write_ply_points
from cadgrasp.cli.main import main
from cadgrasp.examples import DEMO_SCENE
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.pipeline import PipelineConfig
from cadgrasp.predict import STAGES, CADGrasp, PredictConfig, prediction_columns, save_prediction
from cadgrasp.rendering import backproject
from cadgrasp.stage1 import OracleViewConfig, oracle_view
from cadgrasp.stage1.learned import LearnedStage1Config
from cadgrasp.stage2 import OptimizerConfig

SMALL = PredictConfig(
    top=2,
    threads=1,
    stage1=LearnedStage1Config(n_seeds=256, wrist_top_k=2),
    # every candidate optimized, so the pose checks below always have grasps to look at
    pipeline=PipelineConfig(skip_invalid=False, optimizer=OptimizerConfig(iterations=10, particles=2)),
)
SMALL_FLAGS = ["--n-seeds", "256", "--wrist-top-k", "2", "--iterations", "10", "--particles", "2", "--threads", "1"]


@pytest.fixture(scope="module")
def view():
    scene = load_scene(DEMO_SCENE)
    ov = oracle_view(scene, config=OracleViewConfig(tries=4))
    obs = ov.observation
    if obs.image_hw is None:
        obs = dataclasses.replace(obs, image_hw=(ov.view.height, ov.view.width))
    return scene, ov.view, obs


@pytest.fixture(scope="module")
def predicted(view):
    scene, _, obs = view
    model = CADGrasp.from_pretrained(config=SMALL)
    return model, model(obs, object_names=scene.object_names())


def test_prediction_poses_joints_objects_and_timings(view, predicted):
    scene, _, obs = view
    model, pred = predicted
    assert len(pred) == 2 and pred.n_candidates == 2
    assert np.allclose(pred.T_table_camera @ pred.T_camera_wrist, pred.T_table_wrist, atol=1e-9)
    assert np.allclose(pred.T_table_camera, obs.T_table_camera)
    J = len(pred.joint_names)
    assert pred.q.shape == pred.q_pregrasp.shape == pred.q_squeeze.shape == (2, J)
    assert not np.allclose(pred.q_pregrasp, pred.q) and not np.allclose(pred.q_squeeze, pred.q)
    # the pre-grasp wrist is backed off 10 cm along palm +z (the evaluator's protocol)
    assert np.allclose(np.linalg.norm(pred.T_table_pregrasp[:, :3, 3] - pred.T_table_wrist[:, :3, 3], axis=1), 0.10)
    assert set(STAGES) | {"postprocessing", "total"} == set(pred.timings)
    assert pred.timings["total"] >= sum(pred.timings[k] for k in STAGES) and pred.timings["ibs_generation"] > 0
    assert pred.seconds_per_grasp["total"] == pytest.approx(pred.timings["total"] / 2)
    # the learned stage 1 anchors each IBS frame at a seed point of the observation
    assert np.all(pred.seed_index >= 0)
    origins = np.array([c.ibs.T_table_ibs[:3, 3] for c in pred.candidates])
    assert np.allclose(obs.points_table[pred.seed_index], origins, atol=1e-6)
    # each grasp is on the labelled object nearest its grasp point
    assert set(pred.target) <= set(scene.object_names()) and np.all(pred.object_label >= 1)
    assert list(pred.energy) == sorted(pred.energy) and np.allclose(pred.score, -pred.energy)
    assert model.default_weights and set(model.models) == {"scene", "wrist", "ibs"}
    assert all(len(m["sha256"]) == 64 for m in model.models.values())


def test_config_carries_seed_and_device_into_every_stage():
    from cadgrasp.errors import ConfigError

    cfg = dataclasses.replace(SMALL, seed=3)
    assert cfg.stage1.seed == cfg.pipeline.optimizer.seed == cfg.pipeline.inputs.seed == 3
    assert cfg.stage1.n_seeds == 256 and cfg.pipeline.optimizer.iterations == 10  # the rest is kept
    assert cfg.stage1.device == cfg.pipeline.device == "cpu"
    for bad in ({"top": 0}, {"hand": "shadow"}, {"max_points": 0}, {"device": "tpu"}):
        with pytest.raises(ConfigError):
            PredictConfig(**bad)


def test_allegro_zero_shot_from_the_leap_trained_stage1(view, predicted):
    from cadgrasp.kinematics import get_hand

    model, _ = predicted
    allegro = CADGrasp(model.stage1, dataclasses.replace(SMALL, hand="allegro"))
    pred = allegro(view[2])
    assert pred.hand == "allegro" and pred.joint_names == get_hand("allegro").joint_names
    assert len(pred) == 2 and pred.q_squeeze.shape == (2, get_hand("allegro").num_joints)
    assert pred.target == [None, None] and np.all(pred.object_label >= 1)  # labelled, but no names given


def test_save_prediction_files_load_back(tmp_path, view, predicted):
    model, pred = predicted
    files = save_prediction(pred, tmp_path, view[2], config=model.config, models=model.models)
    assert {"grasps", "png", "html", "report"} <= set(files) and all(p.is_file() for p in files.values())
    g = load_grasps(files["grasps"])
    assert np.allclose(g.T_table_wrist, pred.T_table_wrist) and np.allclose(g.q, pred.q)
    assert g.target == pred.target and np.allclose(g.score, pred.score)
    cols = prediction_columns(g)
    assert np.allclose(cols["T_camera_wrist"], pred.T_camera_wrist, atol=1e-9)
    assert np.allclose(cols["q_pregrasp"], pred.q_pregrasp) and np.allclose(cols["q_squeeze"], pred.q_squeeze)
    rep = json.loads(files["report"].read_text())
    assert rep["format"] == "cadgrasp.predict_report" and rep["config"]["top"] == 2
    assert rep["models"]["ibs"]["sha256"] == model.models["ibs"]["sha256"]
    assert [r["energy"] for r in rep["grasps"]] == pytest.approx(list(pred.energy))
    assert rep["runtime"]["paper_seconds_per_grasp"]["total"] == 6.51
    html = files["html"].read_text()
    assert "<script src" not in html and "http" not in html.split("<script>")[1]  # offline: nothing fetched
    assert Image.open(files["png"]).getextrema() != ((255, 255),) * 3


def _depth_inputs(tmp_path, view, with_pose: bool):
    _, v, _ = view
    png = tmp_path / "depth.png"
    Image.fromarray(np.round(v.depth * 1000).astype(np.uint16)).save(png)
    cam = tmp_path / "camera.json"
    save_camera_json(CameraSpec(v.K, v.width, v.height, 0.001, v.T_table_camera if with_pose else None), cam)
    return png, cam


@pytest.mark.parametrize("with_pose", [True, False], ids=["T_table_camera", "intrinsics-only"])
def test_cli_predict_depth(tmp_path, capsys, view, with_pose):
    png, cam = _depth_inputs(tmp_path, view, with_pose)
    out = tmp_path / "out"
    argv = ["predict", "--depth", str(png), "--camera", str(cam), "--top", "2", "--out", str(out), "--json"]
    assert main(argv + SMALL_FLAGS) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["table"]["source"] == ("given" if with_pose else "fitted")
    if not with_pose:  # the fitted table is the rendered one: normal = the table z axis seen from the camera
        z_camera = view[1].T_table_camera[2, :3]  # table z in the camera frame: row 2 of R_table_camera
        assert np.dot(rep["table"]["normal_camera"], z_camera) > 0.999
        assert rep["table"]["inlier_fraction"] > 0.3
    assert rep["n_candidates"] == 2 and rep["n_grasps"] <= 2
    assert set(rep["timings_s"]) >= {"scene_network", "wrist_sampling", "ibs_generation", "ibs_ranking", "total"}
    T_tc = np.array(rep["table"]["T_table_camera"])
    for g in rep["grasps"]:
        assert np.allclose(T_tc @ np.array(g["T_camera_wrist"]), np.array(g["T_table_wrist"]), atol=1e-5)
        assert set(g["pregrasp_joints"]) == set(g["joints"]) == set(g["squeeze_joints"])
    assert len(load_grasps(out / "grasps.json")) == rep["n_grasps"]
    assert (out / "prediction.html").is_file() and (out / "report.json").is_file()


def test_cli_predict_cloud_ply_and_text_output(tmp_path, capsys, view):
    _, v, _ = view
    pc, _ = backproject(v)
    ply = write_ply_points(pc, tmp_path / "cloud.ply")
    _, cam = _depth_inputs(tmp_path, view, with_pose=True)
    out = tmp_path / "out"
    argv = ["predict", "--cloud", str(ply), "--camera", str(cam), "--top", "2", "--out", str(out), "--seed", "1"]
    assert main(argv + SMALL_FLAGS) == 0
    text = capsys.readouterr().out
    assert "table plane: given" in text and "timings: scene network" in text and "wrote " in text
    assert "default weights" in text and (out / "grasps.json").is_file()


@pytest.fixture
def bad_inputs(tmp_path, view):
    png, cam = _depth_inputs(tmp_path, view, with_pose=False)
    nan = tmp_path / "nan.npy"
    np.save(nan, np.full((100, 3), np.nan))
    return {"png": str(png), "cam": str(cam), "nan": str(nan), "missing": str(tmp_path / "missing.png")}


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--depth", "{png}"], "--depth needs --camera"),
        (["--depth", "{png}", "--camera", "{cam}", "--cloud", "{nan}"], "not both"),
        (["--depth", "{png}", "--camera", "{cam}", "--hand", "shadow"], "unknown hand 'shadow'"),
        (["--cloud", "{nan}"], "NaN"),
        (["--depth", "{missing}", "--camera", "{cam}"], "{missing}"),
        ([], "no input"),
    ],
    ids=["depth-without-camera", "depth-and-cloud", "unknown-hand", "nan-cloud", "missing-file", "no-input"],
)
def test_cli_predict_bad_input_is_one_line(capsys, bad_inputs, argv, fragment):
    assert main(["predict", *(a.format(**bad_inputs) for a in argv)]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("cadgrasp predict") and fragment.format(**bad_inputs) in lines[0], lines[0]


def test_every_predict_flag_shows_its_default():
    import argparse
    import re

    from cadgrasp.cli.main import build_parser

    root = build_parser(["predict"])
    p = next(a for a in root._actions if isinstance(a, argparse._SubParsersAction)).choices["predict"]
    flags = [a for a in p._actions if a.option_strings and not isinstance(a, argparse._HelpAction)]
    assert {"--depth", "--camera", "--cloud", "--cloud-frame", "--mask", "--color", "--hand", "--top"} <= {
        f for a in flags for f in a.option_strings
    }
    for a in flags:
        if a.option_strings != ["--json"]:
            assert a.help and re.search(r"\((default: [^)]+|required)\)$", a.help), f"{a.option_strings}: {a.help!r}"


def test_stage2_flags_reach_the_optimizer_and_keep_the_rest():
    from cadgrasp.cli.main import build_parser
    from cadgrasp.cli.predict import config_from
    from cadgrasp.stage2 import EnergyWeights, OptimizerConfig

    args = build_parser(["predict"]).parse_args(["predict", "--cloud", "c.npy", "--table-weight", "0"])
    opt = config_from(args).pipeline.optimizer
    assert opt.weights == EnergyWeights(table=0.0)  # the official energies; the other weights untouched
    assert opt.table_margin_m == OptimizerConfig().table_margin_m
    args = build_parser(["predict"]).parse_args(["predict", "--cloud", "c.npy", "--table-margin-m", "0.01"])
    opt = config_from(args).pipeline.optimizer
    assert opt.table_margin_m == 0.01 and opt.weights == EnergyWeights()
    args = build_parser(["predict"]).parse_args(["predict", "--cloud", "c.npy", "--penetration-weight", "3000"])
    assert config_from(args).pipeline.optimizer.weights == EnergyWeights(penetration=3000.0)


def test_contact_weight_and_stage2_seed_flags_reach_the_optimizer():
    from cadgrasp.cli._stage2_args import optimizer_from_args
    from cadgrasp.cli.main import build_parser
    from cadgrasp.cli.predict import config_from
    from cadgrasp.stage2 import EnergyWeights, OptimizerConfig

    args = build_parser(["predict"]).parse_args(["predict", "--cloud", "c.npy", "--contact-weight", "2", "--seed", "3"])
    opt = config_from(args).pipeline.optimizer
    assert opt.weights == EnergyWeights(contact=2.0) and opt.seed == 3  # predict's --seed seeds stage 2 as well
    assert opt.particles == OptimizerConfig().particles
    # bench oracle has no seed of its own: --stage2-seed
    args = build_parser(["bench"]).parse_args(["bench", "oracle", "data/test", "--stage2-seed", "2"])
    assert optimizer_from_args(args) == OptimizerConfig(seed=2)
