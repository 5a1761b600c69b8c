"""`cadgrasp bench ...` and `cadgrasp demo`: smoke runs with tiny settings, and the help shows every default.

Defaults come from the config dataclasses only: the help of each flag shows the dataclass default, and a run
without the flag reports the dataclass value.
"""

import argparse
import dataclasses
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from cadgrasp.cli.main import build_parser, main
from cadgrasp.sim_eval import REASONS, EvalConfig

BOXES = Path(__file__).resolve().parents[1] / "examples" / "oracle_boxes"
BENCHES = ("eval", "scenes", "ibs", "synth", "oracle", "models")


def _subparser(*path: str) -> argparse.ArgumentParser:
    p = build_parser()
    for name in path:
        sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
        p = sub.choices[name]
    return p


@pytest.mark.parametrize("command", [("bench", b) for b in BENCHES] + [("demo",)], ids=" ".join)
def test_every_flag_has_help_with_its_default(command):
    p = _subparser(*command)
    flags = [a for a in p._actions if a.option_strings and not isinstance(a, argparse._HelpAction)]
    assert any("--json" in a.option_strings for a in flags), f"{' '.join(command)} has no --json"
    for a in flags:
        if a.option_strings == ["--json"]:
            continue
        assert a.help and re.search(r"\((default: [^)]+|required)\)$", a.help), f"{a.option_strings}: {a.help!r}"
    for a in p._actions:  # positionals say what they hold
        if not a.option_strings and not isinstance(a, argparse._SubParsersAction):
            assert a.help and "default" in a.help or "required" in a.help, a.help


def _help(command: tuple[str, ...], flag: str) -> str:
    p = _subparser(*command)
    return next(a.help for a in p._actions if flag in a.option_strings)


def test_bench_defaults_are_the_jobs_defaults():
    from cadgrasp.data.synth import SynthRequest
    from cadgrasp.ibs.grid import IBSGrid
    from cadgrasp.stage2 import OptimizerConfig

    # `bench synth` measures the `cadgrasp synth` job: the same rounds and iterations, shown in the help
    synth = ("bench", "synth")
    assert _help(synth, "--max-rounds").endswith(f"(default: {SynthRequest().max_rounds})")
    assert _help(synth, "--iterations").endswith(f"(default: {SynthRequest().synth.iterations})")
    assert SynthRequest().max_rounds == 2 and SynthRequest().synth.iterations is not None
    flags = {f for a in _subparser(*synth)._actions for f in a.option_strings}
    assert "--scenes" not in flags and "--num-scenes" in flags and "--folder" not in flags
    assert _help(("bench", "ibs"), "--resolution").endswith(f"(default: {IBSGrid().resolution})")
    oracle = ("bench", "oracle")
    assert _help(oracle, "--particles").endswith(f"(default: {OptimizerConfig().particles})")
    assert _help(oracle, "--iterations").endswith(f"(default: {OptimizerConfig().iterations})")
    assert "--num-objects" in {f for a in _subparser("bench", "eval")._actions for f in a.option_strings}


def test_bench_eval_tiny(capsys):
    assert main(["bench", "eval", "--trials", "2", "--num-objects", "2", "--workers", "1", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    c = r["config"]
    assert c["num_objects"] == 2 and c["trials"] == 2 and c["workers"] == 1 and c["mode"] == "protocol"
    assert isinstance(r["trials_per_hour"], float) and r["trials_per_hour"] > 0 and r["device"]["cpu_count"] >= 1
    assert main(["bench", "eval", "--trials", "1", "--num-objects", "1", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "evaluator benchmark: hand leap, 1 objects, 1 trials" in out and "device:" in out
    assert r["us_per_physics_step"] > 0 and "verdict_agreement" not in r
    bars = r["bars"]  # the judge's speed bar at its number; the agreement bar unmeasured without --verdicts
    assert bars["trials_per_hour"]["bar"] == 30_000 and bars["verdict_agreement"]["met"] is None
    assert bars["trials_per_hour"]["met"] == (r["trials_per_hour"] >= 30_000)


@pytest.mark.slow
def test_bench_eval_judges_a_datasets_stored_grasps_again(capsys, tmp_path):
    """--verdicts DIR: every stored grasp of DIR judged again; the bundled grasp, stored twice, still succeeds and a
    copy far from the box does not."""
    from cadgrasp.data.layout import DatasetLayout
    from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
    from cadgrasp.formats import load_grasps, save_grasps

    root = tmp_path / "d"
    root.mkdir()
    shutil.copy(BOX_SCENE, root / "box.json")
    g = load_grasps(BOX_GRASPS["leap"]).subset(np.zeros(3, int))
    g.target = ["box"] * 3
    g.T_table_wrist[2, :3, 3] += [0.5, 0.5, 0.0]
    save_grasps(g, DatasetLayout(root).grasps("box"))
    argv = ["bench", "eval", "--trials", "1", "--num-objects", "1", "--workers", "1", "--verdicts", str(root)]
    assert main([*argv, "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["verdicts_judged"] == 3 and r["verdict_agreement"] == pytest.approx(2 / 3)
    assert r["bars"]["verdict_agreement"] == {"value": pytest.approx(2 / 3), "bar": 0.99, "met": False}
    assert main(argv) == 0
    assert "judged again: 66.7% of 3 still succeed" in capsys.readouterr().out


@pytest.mark.slow
def test_bench_oracle_on_the_bundled_boxes(capsys):
    from cadgrasp.stage2 import EnergyWeights

    argv = ["bench", "oracle", str(BOXES), "--max-grasps", "2", "--iterations", "4", "--no-ablations"]
    seeds = ["--stage2-seed", "1", "--stage2-seeds", "2"]
    assert main([*argv, "--no-recovery", "--ibs-source", "complete", *seeds, "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    c = r["config"]
    assert c["grasps"] == 2 and c["iterations"] == 4 and c["particles"] == 5 and c["dataset"] == str(BOXES)
    assert c["stage2_seed"] == 1 and c["energy_weights"] == dataclasses.asdict(EnergyWeights(rotation=30.0))  # what ran
    sd = r["ibs_source"]["complete"]["seeds"]  # the bars are judged on the mean over the stage-2 seeds
    assert [x["seed"] for x in sd["per_seed"]] == [1, 2] and c["stage2_seeds"] == 2
    assert sd["per_seed"][0]["success_strict"] == r["ibs_source"]["complete"]["results"]["full"]["success_strict"]
    for mode in ("protocol", "strict"):
        mean = np.mean([x[f"success_{mode}"] for x in sd["per_seed"]])
        assert sd["mean"][f"success_{mode}"] == pytest.approx(mean)
        assert r["ibs_source"]["complete"]["bars"][f"success_{mode}"]["value"] == pytest.approx(mean)
    assert c["invalid_ibs"] == 0 and c["include_invalid_ibs"] is False  # numbers stay numbers
    ev = c["evaluator"]  # what judged the grasps: both modes, the PD-driven wrist of today's evaluator included
    assert ev["protocol"]["mode"] == "protocol" and ev["strict"]["mode"] == "strict"
    assert ev["strict"]["wrist_stiffness_n_m"] == EvalConfig().wrist_stiffness_n_m == 800.0
    assert c["ibs_sources"] == ["complete"] and set(r["ibs_source"]) == {"complete"}
    full = r["ibs_source"]["complete"]["results"]
    assert set(full) == {"full"} and 0.0 <= full["full"]["success_protocol"] <= 1.0
    assert full["full"]["penetration_mm"]["max"] >= 0 and r["reference_penetration_mm"]["max"] >= 0
    for mode in ("protocol", "strict"):  # why the failures failed, counted by the evaluator's reasons
        fails = full["full"][f"failures_{mode}"]
        assert all(isinstance(k, str) and v >= 1 for k, v in fails.items())
        assert sum(fails.values()) == round(2 * (1 - full["full"][f"success_{mode}"]))
    assert r["recovery"] is None
    assert r["device"]["device"] == "cpu"


@pytest.mark.slow
def test_bench_oracle_per_grasp_records_and_attempts(capsys):
    """Each grasp's outcome is reported, and --attempts N measures one particle's success against the best of N."""
    argv = ["bench", "oracle", str(BOXES), "--max-grasps", "3", "--no-ablations", "--no-recovery"]
    assert main([*argv, "--ibs-source", "complete", "--attempts", "2", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    block = r["ibs_source"]["complete"]
    full = block["results"]["full"]
    assert r["config"]["attempts"] == 2 and len(full["grasps"]) == 3
    for mode in ("protocol", "strict"):
        rows = full["grasps"]
        assert np.mean([g[f"success_{mode}"] for g in rows]) == pytest.approx(full[f"success_{mode}"])
        assert all((g[f"reason_{mode}"] is None) == g[f"success_{mode}"] for g in rows)
        a = block["attempts"][mode]
        assert 0.0 <= a["success_one_attempt"] <= a["success_best_of_n"] <= 1.0
        assert a["success_lowest_energy"] <= a["success_best_of_n"]
        assert a["fraction_all_attempts_fail"] == pytest.approx(1.0 - a["success_best_of_n"])
        assert a["fraction_all_attempts_succeed"] <= a["success_one_attempt"]
    assert block["attempts"]["protocol"]["success_best_of_n"] > 0  # the box grasps are easy: real grasps came out
    assert all(g["scene"] and g["penetration_mm"] >= 0 and np.isfinite(g["energy"]) for g in full["grasps"])
    # both strict rules in the same run, with the grasp-pose check's numbers
    rows = full["grasps"]
    assert np.mean([g["success_strict_before"] for g in rows]) == pytest.approx(full["success_strict_before"])
    assert all(g["grasp_penetration_mm"] >= 0 and g["self_penetration_mm"] >= 0 for g in rows)
    assert full["self_penetration_mm"]["p90"] >= full["self_penetration_mm"]["median"] >= 0
    assert set(full["failures_strict"]) <= set(REASONS) and set(full["failures_strict_before"]) <= set(REASONS)
    pen_bar = block["bars"]["grasp_penetration_median_mm"]
    assert pen_bar["bar"] == 2.0 and pen_bar["value"] == full["grasp_penetration_mm"]["median"]


def test_oracle_config_refuses_negative_attempts():
    from cadgrasp.bench.oracle import OracleBenchConfig
    from cadgrasp.errors import ConfigError

    with pytest.raises(ConfigError, match="attempts"):
        OracleBenchConfig(attempts=-1)


@pytest.mark.slow
def test_bench_oracle_observed_only_with_recovery(capsys):
    """Regression: recovery read the complete source's candidates, which --ibs-source observed does not make."""
    argv = ["bench", "oracle", str(BOXES), "--max-grasps", "1", "--iterations", "2", "--particles", "1"]
    assert main([*argv, "--no-ablations", "--ibs-source", "observed", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert set(r["ibs_source"]) == {"observed"} and set(r["recovery"]["labelled_ibs"]) == {"observed"}
    assert r["recovery"]["determined_ibs"]["wrist_cm_median"] >= 0


@pytest.mark.slow
def test_bench_oracle_text_names_configuration_and_device(capsys):
    argv = ["bench", "oracle", str(BOXES), "--max-grasps", "1", "--iterations", "2", "--particles", "1"]
    assert main([*argv, "--no-ablations", "--no-recovery", "--ibs-source", "complete"]) == 0
    out = capsys.readouterr().out
    assert "oracle benchmark: hand leap on leap IBS, 1 grasps" in out and "k = 1, 2 iterations" in out
    assert "device:" in out and "ibs_source complete" in out


def test_bench_oracle_refuses_a_folder_without_grasps(tmp_path, capsys):
    from cadgrasp.examples import BOX_SCENE

    shutil.copy(BOX_SCENE, tmp_path / "box.json")
    assert main(["bench", "oracle", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(tmp_path) in err and "grasps/<scene>.npz" in err and "cadgrasp synth" in err
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["bench", "synth", "{empty}"], "holds no scene files"),
        (["bench", "synth", "{missing}"], "no such folder"),
        (["bench", "synth", "--num-scenes", "0"], "--num-scenes 0"),
        (["bench", "synth", "--max-rounds", "0"], "max_rounds"),
        (["bench", "oracle", "{missing}"], "no such folder"),
        (["bench", "oracle", "{empty}", "--max-grasps", "0"], "--max-grasps 0"),
        (["bench", "oracle", "{empty}", "--ibs-source", "both2"], "--ibs-source"),
        (["bench", "ibs", "--grasps", "0"], "--grasps 0"),
        (["bench", "ibs", "--extent-m", "0"], "--extent-m"),
        (["bench", "scenes", "--size", "4x4"], "--size 4x4"),
        (["bench", "scenes", "--views", "0"], "--views 0"),
        (["bench", "scenes", "--objects", "{missing}", "--count", "1"], "{missing}"),
        (["bench", "eval", "--hand", "leap", "--num-objects", "0"], "--num-objects 0"),
        (["bench", "eval", "--workers", "0"], "--workers"),
        (["demo", "--particles", "0"], "--particles 0"),
        (["demo", "--ibs-source", "both"], "--ibs-source"),
    ],
)
def test_bad_bench_input_is_one_line(tmp_path, capsys, argv, fragment):
    (tmp_path / "empty").mkdir()
    paths = {"empty": str(tmp_path / "empty"), "missing": str(tmp_path / "missing")}
    argv = [a.format(**paths) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err and len(lines) == 1, err
    assert lines[0].startswith("cadgrasp") and fragment.format(**paths) in lines[0], lines[0]


@pytest.mark.slow
def test_demo_json(capsys, tmp_path):
    assert main(["demo", "--oracle", "--json", "--out", str(tmp_path), "--iterations", "20", "--particles", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["mode"] for r in out["designed"]] == ["protocol", "strict"]
    assert out["config"] == {
        "hand": "leap",
        "ibs_source": "observed",
        "out": str(tmp_path),
        "iterations": 20,
        "particles": 2,
        "device": "cpu",
    }
    assert isinstance(out["ibs"]["surface_voxels"], int) and isinstance(out["energy"], float)
    assert out["ibs"]["thumb_voxels"] > 0 and out["ibs"]["force_closure_score"] > 0.7
    assert (tmp_path / "optimized_leap.json").is_file() and (tmp_path / "ibs_optimized.png").is_file()
