"""Mixed densities in one dataset folder (per-density generate jobs) and ``cadgrasp data info``."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cadgrasp.cli.main import main
from cadgrasp.data.generate import GenerateConfig, generate_scenes
from cadgrasp.data.info import INFO_KEYS, InfoConfig, dataset_info
from cadgrasp.data.layout import DENSITY_NAMES, GENERATE_JOBS, RESERVED, DatasetLayout, is_reserved
from cadgrasp.data.render import RenderConfig, render_scenes
from cadgrasp.errors import CadGraspError
from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
from cadgrasp.formats import load_grasps, load_scene, save_grasps
from cadgrasp.formats.manifest import load_job_config
from cadgrasp.scenes.generate import DENSITIES

TRAIN_SMALL = Path(__file__).resolve().parents[1] / "data" / "train_small"


def _scene_bytes(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(root.glob("*.json")) if not is_reserved(p.name)}


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    root = tmp_path_factory.mktemp("mixed")
    for density, count in (("dense", 2), ("random", 1), ("loose", 1)):
        s = generate_scenes(root, density, "primitives", count, seed=0)
        assert s["generated"] == count and s["n_scenes"] == count  # each job counts its own density
    return root


def test_layout_densities_match_the_generator():
    assert DENSITY_NAMES == tuple(DENSITIES)
    lay = DatasetLayout(Path("x"))
    assert lay.manifest("generate-dense") == Path("x/generate-dense.manifest.json")
    assert lay.config("generate-loose") == Path("x/generate-loose.config.json")
    assert {lay.manifest(j).name for j in GENERATE_JOBS} <= RESERVED


def test_densities_share_a_folder_each_resumable_and_hash_checked(tmp_path, mixed):
    root = tmp_path / "d"
    shutil.copytree(mixed, root)
    lay = DatasetLayout(root)
    assert lay.scene_names() == ["dense_00000", "dense_00001", "loose_00000", "random_00000"]
    assert lay.generate_jobs() == ["generate-dense", "generate-random", "generate-loose"]
    for job, density in GENERATE_JOBS.items():
        m = json.loads(lay.manifest(job).read_text())
        assert m["job"] == job and all(s.startswith(density) for s in m["scenes"])
        assert load_job_config(lay.config(job), GenerateConfig).density == density
    assert not (root / "manifest.json").exists() and not (root / "config.json").exists()

    before = _scene_bytes(root)
    with pytest.raises(CadGraspError, match=r"generate-dense outputs made with other settings.*seed.*--overwrite"):
        generate_scenes(root, "dense", "primitives", 2, seed=1)
    again = generate_scenes(root, "random", "primitives", 1, seed=0)  # resumed: nothing to do
    assert (again["generated"], again["skipped"]) == (0, 1)
    grown = generate_scenes(root, "dense", "primitives", 3, seed=0)  # count is not hashed: the set grows
    assert (grown["generated"], grown["skipped"], grown["n_scenes"]) == (1, 2, 3)
    after = _scene_bytes(root)
    assert set(after) - set(before) == {"dense_00002.json"}
    assert all(after[k] == before[k] for k in before)  # the earlier scenes (every density) untouched
    # later jobs see every scene of every density
    r = render_scenes(root, RenderConfig(views=1, size=(32, 24), backend="raycast"))
    assert r["scenes"] == 5 and all(lay.list_views(s) for s in lay.scene_names())

    info = dataset_info(root)
    assert info["scenes"] == 5 and info["densities"] == {"dense": 3, "random": 1, "loose": 1}
    assert info["split"] == "train" and info["grasps"] == 0 and info["hand"] is None
    ids = {f"{sc.meta['object_set']}/{i}" for sc in map(load_scene, lay.scene_files()) for i in sc.meta["object_ids"]}
    assert info["objects"] == len(ids) and 0 < len(ids) <= info["object_instances"]
    assert info["held_fraction"] is None and info["ibs_valid_fraction"] is None and info["notes"]


def test_data_info_cli_json_and_errors(mixed, capsys, tmp_path):
    assert main(["data", "info", str(mixed), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(INFO_KEYS) <= set(out) and out["densities"] == {"dense": 2, "random": 1, "loose": 1}
    assert main(["data", "info", str(mixed)]) == 0
    text = capsys.readouterr().out
    assert "densities" in text and "dense 2, random 1, loose 1" in text
    (tmp_path / "empty").mkdir()
    for bad, says in ((tmp_path / "missing", "no such dataset folder"), (tmp_path / "empty", "no scene files")):
        assert main(["data", "info", str(bad), "--json"]) == 2
        err = capsys.readouterr().err
        assert says in err and "cadgrasp scenes generate" in err and len(err.strip().splitlines()) == 1


def test_train_small_info_reads_the_files_and_writes_nothing():
    before = sorted(p.relative_to(TRAIN_SMALL) for p in TRAIN_SMALL.rglob("*"))
    info = dataset_info(TRAIN_SMALL, InfoConfig(physics=False))  # the judge's figures: the test below
    assert sorted(p.relative_to(TRAIN_SMALL) for p in TRAIN_SMALL.rglob("*")) == before
    lay = DatasetLayout(TRAIN_SMALL)
    grasps = [load_grasps(lay.find_grasps(s)) for s in lay.scene_names()]
    assert info["grasps"] == sum(len(g) for g in grasps) == 509
    assert info["scenes"] == 8 and info["densities"] == {"dense": 8, "random": 0, "loose": 0}
    assert info["hand"] == "leap" and info["split"] == "train" and info["generate_jobs"] == ["generate-dense"]
    ids = {i for s in lay.scene_files() for i in load_scene(s).meta["object_ids"]}
    assert info["objects"] == len(ids)
    # written before the held / target / robust columns: none, and a note per column, never a made-up value
    for key, col in (("held_fraction", "held"), ("target_fraction", "target_lifted"), ("robust_fraction", "robust")):
        assert info[key] is None and any(n.startswith(f"{col}: not stored in 8") for n in info["notes"])
    gaps = np.concatenate([g.extras["contact_gap_max_m"] for g in grasps])
    assert info["contact_gap_mm"]["median"] == pytest.approx(1000 * np.median(gaps), abs=1e-3)


def _box_dataset(root: Path, scenes: dict[str, dict | None]) -> list:
    """Box scenes ``name -> extras`` (None: a grasp file without extras), each with the example LEAP grasp
    repeated to the extras' length."""
    root.mkdir()
    out = []
    for name, extras in scenes.items():
        shutil.copy(BOX_SCENE, root / f"{name}.json")
        g = load_grasps(BOX_GRASPS["leap"])
        n = len(next(iter(extras.values()))) if extras else 2
        g = g.subset(np.zeros(n, int))
        g.extras = {k: np.asarray(v) for k, v in (extras or {}).items()}
        save_grasps(g, DatasetLayout(root).grasps(name))
        out.append(g)
    return out


@pytest.mark.slow
def test_fractions_come_from_the_grasp_columns(tmp_path):
    extras = {
        "held": [True, True, False, True],
        "target_lifted": [True, True, True, False],
        "robust": [True, False, False, False],
        "contact_gap_max_m": [0.001, 0.002, 0.003, 0.010],
    }
    _box_dataset(tmp_path / "d", {"a": extras, "b": None})
    info = dataset_info(tmp_path / "d")
    assert info["grasps"] == 6 and info["scenes"] == 2 and info["hand"] == "leap"
    assert info["held_fraction"] == 0.75 and info["target_fraction"] == 0.75 and info["robust_fraction"] == 0.25
    assert info["contact_gap_mm"] == {"median": 2.5, "p90": pytest.approx(7.9)}
    assert info["grasps_counted"] == {"contact_gap_max_m": 4, "held": 4, "target_lifted": 4, "robust": 4}
    assert any(n.startswith("held: not stored in 1 grasp file(s) (b.npz") for n in info["notes"])
    assert info["densities"]["other"] == 2 and info["split"] is None  # hand-made scenes: no split recorded


@pytest.mark.slow
def test_ibs_valid_fraction_uses_the_complete_scene_rule(tmp_path):
    from cadgrasp.data.ibs_labels import IBSDatasetConfig, compute_dataset_ibs
    from cadgrasp.ibs.ranking import score_candidate
    from cadgrasp.stage1.oracle import OracleStage1

    root = tmp_path / "d"
    (g,) = _box_dataset(root, {"box": None})
    cfg = IBSDatasetConfig().with_resolution(16)
    compute_dataset_ibs(root, cfg)
    info = dataset_info(root)
    # independently: the oracle's complete-scene candidates of the same grasps, scored by stage 2's filter
    oracle = OracleStage1(load_scene(root / "box.json"), g, "complete", cfg.labels)
    valid = [score_candidate(c).valid for c in oracle.candidates("complete")]
    assert info["ibs"] == len(valid) == 2
    assert info["ibs_valid"] == sum(valid) and info["ibs_valid_fraction"] == sum(valid) / 2
    assert dataset_info(root, InfoConfig(ibs=False))["ibs_valid_fraction"] is None


def test_issue12_bars_are_checked_at_their_numbers():
    from cadgrasp.data.info import data_bars

    at = {
        "contact_gap_mm": {"median": 2.0, "p90": 4.0},
        "held_fraction": 1.0,
        "target_fraction": 1.0,
        "ibs_valid_fraction": 0.9,
        "split": "train",
        "scenes": 100,
        "grasps": 5000,
    }
    assert all(v["met"] for v in data_bars(at).values())
    for key, worse in (("grasps", 4999), ("scenes", 99), ("ibs_valid_fraction", 0.899), ("held_fraction", 0.999)):
        assert data_bars({**at, key: worse})[key]["met"] is False
    assert data_bars({**at, "contact_gap_mm": {"median": 2.001, "p90": 4.0}})["contact_gap_median_mm"]["met"] is False
    assert data_bars({**at, "contact_gap_mm": {"median": 2.0, "p90": 4.001}})["contact_gap_p90_mm"]["met"] is False
    test = {**at, "split": "test", "scenes": 30, "densities": {"dense": 10, "random": 10, "loose": 10}}
    bars = data_bars(test)
    assert bars["scenes"]["met"] and bars["scenes_per_density"]["met"] and "grasps" not in bars
    assert (
        data_bars({**test, "densities": {"dense": 9, "random": 11, "loose": 10}})["scenes_per_density"]["met"] is False
    )
    assert data_bars({**at, "ibs_valid_fraction": None})["ibs_valid_fraction"]["met"] is None


def test_judge_figures_measure_the_stored_grasps_now(tmp_path):
    """``penetration_mm``, ``self_penetration_mm`` and ``gentle_squeeze_fraction`` come from the judge, run on the
    stored grasps (the bundled grasp: no penetration either way, held under a gentle squeeze); a grasp pushed into
    the box shows its depth; --no-physics measures nothing."""
    from cadgrasp.sim_eval import EvalConfig, Evaluator, gentle_squeeze

    (g,) = _box_dataset(tmp_path / "d", {"box": None})
    info = dataset_info(tmp_path / "d", InfoConfig(ibs=False))
    assert info["penetration_mm"] == {"median": 0.0, "p90": 0.0}
    assert info["self_penetration_mm"] == {"median": 0.0, "p90": 0.0}
    assert info["judge_bars"]["penetration_p90_mm"]["met"] and info["judge_bars"]["self_penetration_p90_mm"]["met"]
    assert "grasps" not in info["judge_bars"]  # the >= 500 grasps bar is a test split's
    from cadgrasp.data.info import judge_bars

    assert judge_bars({"split": "test", "grasps": 499})["grasps"] == {"value": 499, "bar": 500, "met": False}
    gentle = Evaluator(load_scene(BOX_SCENE), "leap", gentle_squeeze(EvalConfig(mode="strict"))).evaluate(g)
    assert info["gentle_squeeze_fraction"] == gentle.success_rate and info["gentle_squeeze_counted"] == 2
    assert info["gentle_squeeze_fraction_before"] >= info["gentle_squeeze_fraction"]
    pushed = g.subset([0, 1])
    pushed.T_table_wrist[1, 0, 3] -= 0.01  # 1 cm towards the box: its pads go into the +x face
    save_grasps(pushed, DatasetLayout(tmp_path / "d").grasps("box"))
    info = dataset_info(tmp_path / "d", InfoConfig(ibs=False))
    depth = Evaluator(load_scene(BOX_SCENE), "leap").check_pose(pushed.T_table_wrist[1], pushed.q[1]).penetration_m
    assert depth > 0.002 and info["penetration_mm"]["p90"] == pytest.approx(0.9 * 1000 * depth, abs=0.01)
    assert info["judge_bars"]["penetration_p90_mm"]["met"] is False
    none = dataset_info(tmp_path / "d", InfoConfig(ibs=False, physics=False))
    assert none["penetration_mm"] is None and none["gentle_squeeze_fraction"] is None
    assert none["judge_bars"]["penetration_p90_mm"]["met"] is None


def test_a_scene_group_of_another_object_set_shares_the_folder_with_its_own_job(tmp_path, mixed, monkeypatch):
    monkeypatch.setenv("CADGRASP_HOME", str(tmp_path / "home"))
    root = tmp_path / "d"
    shutil.copytree(mixed, root)
    before = _scene_bytes(root)
    s = generate_scenes(root, "loose", "household", 2, seed=0, group="household")
    assert s["generated"] == 2
    lay = DatasetLayout(root)
    assert lay.generate_jobs()[-1] == "generate-household-loose"
    assert lay.manifest("generate-household-loose").is_file() and is_reserved("generate-household-loose.config.json")
    assert not is_reserved("household_loose_00000.json")
    assert {"household_loose_00000", "household_loose_00001"} <= set(lay.scene_names())
    for n in ("household_loose_00000", "household_loose_00001"):
        sc = load_scene(lay.scene(n))
        assert sc.meta["group"] == "household" and sc.meta["object_set"] == "household"
    # the other jobs' scenes are untouched, and the group's job resumes
    assert {k: v for k, v in _scene_bytes(root).items() if not k.startswith("household_")} == before
    assert generate_scenes(root, "loose", "household", 2, seed=0, group="household")["generated"] == 0
    r = dataset_info(root, InfoConfig(ibs=False, physics=False))
    assert r["densities"]["loose"] == 3 and "generate-household-loose" in r["generate_jobs"]
    with pytest.raises(CadGraspError, match="group.*lower-case letters"):
        generate_scenes(root, "loose", "household", 1, group="House Hold")


def test_growth_bars_are_checked_at_the_issue_numbers():
    """A train split's grasps against 15,000 and its dense and household shares against 25 %, at the bar exactly."""
    from cadgrasp.data.info import GROWTH_BARS, growth_bars

    assert GROWTH_BARS == {"train_grasps_min": 15000, "dense_share_min": 0.25, "household_share_min": 0.25}
    at = {
        "split": "train",
        "grasps": 15000,
        "grasps_by_density": {"dense": 3750, "random": 11250},
        "grasps_by_object_set": {"household": 3750, "random_urdfs": 11250},
    }
    assert all(v["met"] for v in growth_bars(at).values())
    short = {**at, "grasps": 14999, "grasps_by_density": {"dense": 3749}, "grasps_by_object_set": {"household": 100}}
    bars = growth_bars(short)
    assert [k for k, v in bars.items() if not v["met"]] == ["grasps", "dense_share", "household_share"]
    assert growth_bars({**at, "split": "test"}) == {}
    assert growth_bars({"split": "train", "grasps": 0})["dense_share"]["met"] is None
