"""`cadgrasp bench main|ablation|runtime` on a tiny dataset: one loose box scene with stored grasps and one dense
box scene without, tiny model and optimizer settings (the shipped weights)."""

import argparse
import json
import re

import numpy as np
import pytest

from cadgrasp.bench.main_bench import MainBenchConfig, summarize, thumb_joints
from cadgrasp.bench.main_rows import ROWS
from cadgrasp.cli.main import build_parser, main
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import ConfigError
from cadgrasp.examples import BOX_SCENE
from cadgrasp.formats import load_scene, save_grasps, save_scene

TINY = [
    "--quick",
    "--seeds", "2",
    "--size", "160x120",
    "--backend", "raycast",
    "--n-points", "3000",
    "--n-seeds", "32",
    "--wrist-top-k", "1",
    "--ibs-steps", "2",
    "--iterations", "10",
    "--particles", "2",
    "--oracle-ibs", "2",
]  # fmt: skip
MODES = ("protocol", "strict")


@pytest.fixture(scope="module")
def data(tmp_path_factory, turned_box_grasps):
    root = tmp_path_factory.mktemp("bench_main")
    scene = load_scene(BOX_SCENE)
    for name, density in (("loose_00000", "loose"), ("dense_00000", "dense")):
        scene.name, scene.meta = name, {"density": density}
        save_scene(scene, root / f"{name}.json")
    save_grasps(turned_box_grasps, DatasetLayout(root).grasps("loose_00000"))
    return root


@pytest.fixture(scope="module")
def run(data, tmp_path_factory):
    """One quick main run with a run folder; the JSON it printed and the folder."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("run") / "bench_quick"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["bench", "main", str(data), *TINY, "--json", "--out", str(out)]) == 0
    return json.loads(buf.getvalue()), out


def test_main_quick_json_has_the_documented_keys(run):
    r, _ = run
    assert set(r["results"]) == {"dense", "random", "loose"}
    for d, by_mode in r["results"].items():
        assert set(by_mode) == set(MODES)
        for mode, by_row in by_mode.items():
            assert set(by_row) == set(ROWS)
            for row, v in by_row.items():
                assert {"success_rate", "n_grasps", "std_over_seeds"} <= set(v), (d, mode, row)
                if v["success_rate"] is None:
                    assert v["n_grasps"] == 0 and v["note"], (d, mode, row)
                    continue
                assert 0.0 <= v["success_rate"] <= 1.0
                assert v["success_rate"] == pytest.approx(v["n_success"] / v["n_grasps"])
                assert len(v["per_seed"]) == 2
    # the loose scene has stored grasps, the dense one none: the oracle is null there with a note
    assert r["results"]["loose"]["protocol"]["oracle"]["n_grasps"] > 0
    assert r["results"]["dense"]["protocol"]["oracle"]["success_rate"] is None
    assert "stored grasps" in r["results"]["dense"]["protocol"]["oracle"]["note"]
    assert r["results"]["random"]["protocol"]["cadgrasp"]["note"] == "no scenes of this density"
    assert r["results"]["dense"]["protocol"]["one_stage"]["n_grasps"] == 2  # one argmax per view and seed
    # the paper's numbers are a separate, labelled object; the run says what it ran on
    assert "another benchmark" in r["paper"]["benchmark"] and r["paper"]["main"]["leap"]["cadgrasp"]["dense"] == 0.865
    assert r["device"]["cpu_count"] >= 1 and r["effective"]["seeds"] == [0, 1]
    assert {m["sha256"] for m in r["models"].values()} and r["weights_note"]
    assert len(r["data"]["scenes_and_grasps_sha256"]) == 64 and "revision" in r["code"]
    assert set(r["thumb_diversity"]["one_stage"]["joints"]) == {"th_cmc", "th_axl", "th_mcp", "th_ipl"}


def test_run_folder_holds_json_markdown_and_pictures(run):
    r, out = run
    md = (out / "main.md").read_text()
    assert "| row | dense | random | loose |" in md and "paper: cadgrasp (another benchmark)" in md
    assert "protocol mode" in md and "strict mode" in md and "Seconds per returned grasp" in md
    grasps = json.loads((out / "main_grasps.json").read_text())
    assert len(grasps) == 2 * 1 * 2 * 3  # scenes x views x seeds x rows, one record per view even without a grasp
    made = [g for g in grasps if g["grasp"]]
    assert made and all(set(g["success"]) == set(MODES) and "penetration_mm" in g for g in made)
    assert all(np.asarray(g["T_table_wrist"]).shape == (4, 4) and len(g["q"]) == 16 for g in made)
    n = sum(v["n_grasps"] for d in r["results"].values() for k, v in d["protocol"].items())
    assert n == len(made)
    assert set(json.loads((out / "main_scenes.json").read_text())) == {"loose_00000", "dense_00000"}
    for png in ["penetration.png", "thumb_th_cmc.png"]:
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "main.json").read_text())["results"] == r["results"]


def test_a_second_run_resumes_from_the_parts(run, data, capsys):
    r, out = run
    assert main(["bench", "main", str(data), *TINY, "--json", "--out", str(out)]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["results"] == r["results"]
    assert again["wall_s"] < r["wall_s"] / 3  # nothing was simulated again


def test_summarize_pools_seeds_and_scenes():
    def rec(seed, scene, ok, grasp=True):
        r = {"row": "x", "density": "loose", "seed": seed, "scene": scene, "grasp": grasp, "note": None}
        return r | ({"success": {"protocol": ok}} if grasp else {"note": "no IBS"})

    recs = [rec(0, "a", True), rec(0, "b", False), rec(1, "a", True), rec(1, "b", True), rec(1, "b", None, False)]
    s = summarize(recs, "loose", "protocol", "x", [0, 1])
    assert s["success_rate"] == pytest.approx(3 / 4) and s["n_grasps"] == 4 and s["n_success"] == 3
    assert s["per_seed"] == [0.5, 1.0] and s["std_over_seeds"] == pytest.approx(0.25)
    assert s["scene_mean_success_rate"] == pytest.approx((1.0 + 0.5) / 2)
    assert s["views_without_grasp"] == 1
    none = summarize([rec(0, "a", None, False)], "loose", "protocol", "x", [0])
    assert none["success_rate"] is None and none["note"] == "no IBS" and none["std_over_seeds"] is None


def test_config_errors_and_thumb_joints():
    with pytest.raises(ConfigError, match="rows"):
        MainBenchConfig(rows=("two_stage",))
    with pytest.raises(ConfigError, match="densities"):
        MainBenchConfig(densities=("crowded",))
    c = MainBenchConfig(quick=True)
    assert c.scene_count == 2 and c.view_count == 1 and MainBenchConfig().view_count == 2
    assert thumb_joints("leap") == [12, 13, 14, 15]  # th_cmc, th_axl, th_mcp, th_ipl


@pytest.mark.parametrize("bench", ["main", "ablation", "runtime"])
def test_every_flag_has_help_with_its_default(bench):
    p = build_parser()
    for name in ("bench", bench):
        sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
        p = sub.choices[name]
    for a in p._actions:
        if a.option_strings and a.option_strings != ["--json"] and not isinstance(a, argparse._HelpAction):
            assert a.help and re.search(r"\(default: [^)]+\)$", a.help), f"{a.option_strings}: {a.help!r}"
