import json
import subprocess
import sys

import pytest

from cadgrasp.cli.main import main
from cadgrasp.examples import BOX_GRASPS, BOX_SCENE


@pytest.mark.slow
def test_demo_json(capsys, tmp_path):
    assert main(["demo", "--oracle", "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["mode"] for r in out["designed"]] == ["protocol", "strict"]
    assert all(r["success_rate"] == 1.0 for r in out["designed"])
    # the grasp optimized from the IBS holds (protocol; strict by the rule before the grasp-pose checks); under the
    # new rule strict mode names what stage 2 still gets wrong (tests/test_pipeline.py's xfail)
    assert out["optimized"][0]["success_rate"] == 1.0 and out["optimized_strict_before"]["success_rate"] == 1.0
    strict = out["optimized"][1]["records"][0]
    assert strict["success"] or strict["reason"] in ("grasp_penetration", "self_collision")
    assert strict["grasp_penetration_m"] >= 0 and strict["self_penetration_m"] >= 0
    assert out["ibs"]["thumb_voxels"] > 0 and out["ibs"]["force_closure_score"] > 0.7
    assert (tmp_path / "optimized_leap.json").is_file() and (tmp_path / "ibs_optimized.png").is_file()


@pytest.mark.slow
def test_learned_demo_reports_what_it_measured(capsys, tmp_path):
    small = ["--n-seeds", "256", "--wrist-top-k", "2", "--top", "2", "--iterations", "10", "--particles", "2"]
    assert main(["demo", "--json", "--out", str(tmp_path), *small]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["demo"] == "learned" and "briefly trained" in out["weights_note"]
    assert set(out["weights"]) == {"scene", "wrist", "ibs"} and out["n_candidates"] == 2
    n = len(out["grasps"])
    assert [r["mode"] for r in out["evaluation"].values()] == ["protocol", "strict"]
    assert all(r["n"] == n for r in out["evaluation"].values())
    s, records = out["summary"], {m: r["records"] for m, r in out["evaluation"].items()}
    assert s["protocol_successes"] == sum(r["success"] for r in records["protocol"])
    assert s["strict_successes"] == sum(r["success"] for r in records["strict"])
    assert s["target_held"] == sum(r["held"] for r in records["strict"])
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["extra"]["evaluation"]["n"] == n and rep["extra"]["scene"] == "loose_00000"
    assert (tmp_path / "prediction.png").is_file() and (tmp_path / "prediction.html").is_file()
    w = out["demo_wall"]  # issue 14's one-minute goal, reported beside the measured time (not asserted on)
    assert w["goal_s"] == 60.0 and w["wall_s"] > 0 and w["goal_met"] == (w["wall_s"] <= 60.0)
    assert rep["extra"]["demo_wall"] == w
    assert main(["demo", "--ibs-source", "complete"]) == 2  # an oracle-demo flag without --oracle
    assert "--oracle" in capsys.readouterr().err


def test_eval_json_has_the_promised_fields(capsys):
    assert main(["eval", str(BOX_SCENE), str(BOX_GRASPS["leap"]), "--mode", "strict", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"success_rate", "n", "mode", "records"} <= set(out)
    assert out["mode"] == "strict" and out["n"] == 1
    assert {"success", "reason", "lift_height_m", "contacts_after_lift"} <= set(out["records"][0])


def test_eval_text_output(capsys):
    assert main(["eval", str(BOX_SCENE), str(BOX_GRASPS["leap"])]) == 0
    assert "success rate: 1.000 (1/1, protocol mode)" in capsys.readouterr().out


def test_bad_input_exits_2_with_a_message(tmp_path, capsys):
    bad = tmp_path / "g.json"
    bad.write_text(json.dumps({"format": "cadgrasp.grasps", "version": 1, "hand": "shadow", "grasps": []}))
    assert main(["eval", str(BOX_SCENE), str(bad)]) == 2
    err = capsys.readouterr().err
    assert "unknown hand 'shadow'" in err and "leap" in err


def test_hands_list_and_check(capsys):
    assert main(["hands", "list", "--json"]) == 0
    names = [r["name"] for r in json.loads(capsys.readouterr().out)]
    assert {"leap", "allegro"} <= set(names)
    assert main(["hands", "check", "--hand", "leap", "--json", "--fk-samples", "8"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ok"] and rep["fk_max_error_m"] < 1e-5
    assert main(["hands", "check", "--hand", "nope"]) == 2


def test_assets_list(capsys):
    assert main(["assets", "list", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {a["name"] for a in out["assets"]} == {"hands/leap", "hands/allegro", "objects/random_urdfs"}


def test_assets_fetch_json_of_cached_assets(capsys):
    from cadgrasp.assets import is_fetched

    if not is_fetched("hands/leap"):
        pytest.skip("hands/leap not in the cache (fetching would need the network)")
    assert main(["assets", "fetch", "hands/leap", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out["fetched"]) == ["hands/leap"] and out["fetched"]["hands/leap"].startswith(out["cache_root"])


def test_eval_flags_come_from_eval_config(capsys):
    from cadgrasp.sim_eval import EvalConfig

    args = ["eval", str(BOX_SCENE), str(BOX_GRASPS["leap"]), "--workers", "1", "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["mode"] == EvalConfig().mode  # the default is the dataclass's, not re-declared by the CLI
    assert out["config"]["n_workers"] == 1


def test_bench_eval_runs_and_reports_configuration(capsys):
    assert main(["bench", "eval", "--trials", "2", "--num-objects", "3", "--workers", "1", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["config"]["num_objects"] == 3 and r["device"]["cpu_count"] >= 1 and r["trials_per_hour"] > 0


def test_console_script_is_installed():
    out = subprocess.run([sys.executable, "-m", "cadgrasp.cli.main", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and "cadgrasp" in out.stdout


def test_scenes_generate_render_show(tmp_path, capsys):
    out = tmp_path / "scenes"
    assert (
        main(
            [
                "scenes",
                "generate",
                str(out),
                "--density",
                "loose",
                "--objects",
                "primitives",
                "--count",
                "2",
                "--seed",
                "1",
                "--json",
            ]
        )
        == 0
    )
    s = json.loads(capsys.readouterr().out)
    assert s["n_scenes"] == 2 and s["generated"] == 2
    assert (
        main(["scenes", "render", str(out), "--views", "2", "--size", "64x48", "--backend", "raycast", "--json"]) == 0
    )
    r = json.loads(capsys.readouterr().out)
    assert r["views_written"] == 4 and sorted(p.name for p in (out / "views" / "loose_00000").iterdir()) == [
        "view_0000.npz",
        "view_0001.npz",
    ]
    assert (
        main(["scenes", "render", str(out), "--views", "2", "--size", "64x48", "--backend", "raycast", "--json"]) == 0
    )
    assert json.loads(capsys.readouterr().out)["views_skipped"] == 4  # resumed: nothing redone
    png = tmp_path / "show.png"
    assert main(["scenes", "show", str(out / "loose_00000.json"), "--out", str(png), "--backend", "raycast"]) == 0
    from PIL import Image

    assert Image.open(png).size[0] >= 2 * 480
    assert main(["scenes", "render", str(tmp_path / "nothing"), "--views", "1"]) == 2


def test_bench_scenes_reports_rates(capsys):
    assert (
        main(
            [
                "bench",
                "scenes",
                "--count",
                "2",
                "--density",
                "loose",
                "--views",
                "2",
                "--size",
                "64x48",
                "--backend",
                "raycast",
                "--json",
            ]
        )
        == 0
    )
    r = json.loads(capsys.readouterr().out)
    assert r["scenes_per_minute"] > 0 and r["views_per_second"] > 0 and r["config"]["backend"] == "raycast"


@pytest.mark.slow
def test_ibs_compute_and_show(tmp_path, capsys):
    import shutil

    d = tmp_path / "data"
    (d / "grasps").mkdir(parents=True)
    shutil.copy(BOX_SCENE, d / "box.json")
    shutil.copy(BOX_GRASPS["leap"], d / "grasps" / "box.json")
    assert main(["scenes", "render", str(d), "--views", "1", "--size", "64x48", "--backend", "raycast", "--json"]) == 0
    capsys.readouterr()
    assert main(["ibs", "label", str(d), "--views", "all", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["ibs_written"] == 1 and s["with_thumb_and_other_contact"] == 1.0 and s["visible_fraction"] == 1.0
    assert json.loads((d / "ibs" / "config.json").read_text())["config"]["views"] == "all"  # resolved config beside
    assert main(["ibs", "label", str(d), "--views", "all", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["scenes_skipped"] == 1
    for out in ("ibs.png", "ibs.html"):
        assert main(["ibs", "show", str(d), "--scene", "box", "--out", str(tmp_path / out)]) == 0
        assert (tmp_path / out).stat().st_size > 1000
    capsys.readouterr()
    # the earlier grammar still works for one release, with a deprecation line: --json before show kept
    assert main(["ibs", str(d), "--json", "show", "--out", str(tmp_path / "j.png")]) == 0
    out = capsys.readouterr()
    assert "deprecated; use `cadgrasp ibs show" in out.err
    shown = json.loads(out.out)
    assert shown["scene"] == "box" and shown["grasp"] == 0 and shown["thumb_voxels"] > 0
    html = (tmp_path / "ibs.html").read_text()
    assert "<script>" in html and "http" not in html.split("<script>")[1]  # self-contained
    assert main(["ibs", "show", str(tmp_path), "--out", str(tmp_path / "x.png")]) == 2
    assert main(["ibs", "label", str(d), "--resolution", "20"]) == 2  # other settings: refused, not silently stale
    assert "other settings" in capsys.readouterr().err


def test_bench_ibs(capsys):
    assert main(["bench", "ibs", "--grasps", "2", "--resolution", "20", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["labels_per_second"] > 0 and r["config"]["resolution"] == 20


@pytest.mark.slow
def test_bench_oracle_smoke(capsys):
    from pathlib import Path

    data = Path(__file__).resolve().parents[1] / "examples" / "oracle_boxes"
    assert (
        main(
            [
                "bench",
                "oracle",
                str(data),
                "--max-grasps",
                "1",
                "--iterations",
                "4",
                "--no-ablations",
                "--json",
            ]
        )
        == 0
    )
    r = json.loads(capsys.readouterr().out)
    assert r["config"]["grasps"] == 1 and r["config"]["invalid_ibs"] == 0  # the box grasps' IBS pass the filter
    for source in ("complete", "observed"):
        res = r["ibs_source"][source]["results"]
        assert set(res) == {"full"} and 0.0 <= res["full"]["success_protocol"] <= 1.0
    assert r["reference_penetration_mm"]["max"] >= 0
    rec = r["recovery"]
    assert set(rec) == {"labelled_ibs", "determined_ibs"}
    assert rec["determined_ibs"]["wrist_cm_median"] >= 0
    assert 0 <= rec["labelled_ibs"]["complete"]["fraction_wrist_within_1cm"] <= 1


@pytest.mark.slow
def test_synth_json_then_eval_confirms(tmp_path, capsys):
    import shutil

    shutil.copy(BOX_SCENE, tmp_path / "box.json")
    args = ["synth", str(tmp_path), "--grasps-per-object", "1", "--preset", "quick", "--batch", "3", "--workers", "1"]
    assert main([*args, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)["grasps"]
    assert out["scenes"] == 1 and out["candidates"] == 3 and out["kept"] <= min(1, out["validated"])
    cfg = json.loads((tmp_path / "grasps" / "config.json").read_text())["config"]  # the preset under the flags
    assert (cfg["batch"], cfg["max_rounds"], cfg["synth"]["iterations"], cfg["hand"]) == (3, 1, 60, "leap")
    assert set(out["rejected"]) >= {"penetration", "pregrasp_collision", "not_lifted"}
    if out["kept"]:
        grasps = str(tmp_path / "grasps" / "box.npz")
        assert main(["eval", str(tmp_path / "box.json"), grasps, "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["success_rate"] == 1.0
    assert main(args) == 0  # resumed: nothing to do
    assert "1 already done" in capsys.readouterr().out
    assert main([*args[:3], "2", *args[4:]]) == 2  # other settings in the same folder
    assert "pass --grow to keep its 1 finished scenes" in capsys.readouterr().err  # ... that only grow the set
    assert main([*args[:3], "2", *args[4:], "--grow"]) == 0  # grown: the finished scene stays
    assert "1 already done" in capsys.readouterr().out
    m = json.loads((tmp_path / "grasps" / "manifest.json").read_text())
    assert m["config"]["grasps_per_object"] == 2 and set(m["earlier_configs"]) == {m["scenes"]["box"]["config_sha256"]}
    assert main([*args[:3], "2", "--preset", "quick", "--batch", "4", "--workers", "1", "--grow"]) == 2
    assert "other settings (differing: batch)" in capsys.readouterr().err  # not a growth


def test_help_does_not_import_the_library():
    code = (
        "import sys, contextlib, io\n"
        "from cadgrasp.cli.main import main\n"
        "with contextlib.redirect_stdout(io.StringIO()) as out:\n"
        "    assert main(['--help']) == 0\n"
        "assert 'synth' in out.getvalue() and 'ibs' in out.getvalue()\n"
        "heavy = ('torch', 'mujoco', 'cadgrasp.data.synth', 'cadgrasp.cli.bench')\n"
        "heavy = sorted(m for m in heavy if m in sys.modules)\n"
        "assert not heavy, heavy\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_command_table_help_matches_the_modules():
    import argparse

    from cadgrasp.cli.main import COMMANDS, build_parser

    for name, (_, help_line) in COMMANDS.items():
        root = build_parser([name])
        sub = next(a for a in root._actions if isinstance(a, argparse._SubParsersAction))
        listed = {c.dest: c.help for c in sub._choices_actions}
        assert listed[name] == help_line, f"{name}: main.COMMANDS says {help_line!r}, the module {listed[name]!r}"


@pytest.mark.parametrize("command", ["scenes", "synth", "ibs"])
def test_every_flag_has_help_with_its_default(command):
    import argparse

    from cadgrasp.cli.main import build_parser

    def walk(p: argparse.ArgumentParser, path: str):
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    yield from walk(sp, f"{path} {name}")
            else:
                yield path, a

    n = 0
    for path, a in walk(build_parser([command]), "cadgrasp"):
        if not path.startswith(f"cadgrasp {command}") or a.dest == "help" or not a.option_strings:
            continue
        n += 1
        assert a.help, f"{path} {a.option_strings} has no help"
        if a.dest != "json":
            assert "default" in a.help or "required" in a.help, f"{path} {a.option_strings}: no default shown"
    assert n >= 5


def test_synth_flags_come_from_the_request():
    from cadgrasp.cli.main import build_parser
    from cadgrasp.cli.synth import request_from_args
    from cadgrasp.data.synth import SYNTH_PRESETS, SynthRequest

    parse = build_parser(["synth"]).parse_args
    assert request_from_args(parse(["synth", "D"])) == SynthRequest()
    assert request_from_args(parse(["synth", "D", "--preset", "quick"])) == SYNTH_PRESETS["quick"]
    r = request_from_args(parse(["synth", "D", "--preset", "quick", "--iterations", "7", "--seed", "3"]))
    assert (r.synth.iterations, r.seed, r.batch) == (7, 3, SYNTH_PRESETS["quick"].batch)


def test_progress_is_one_line_per_item_where_stderr_is_a_log(capsys):
    from cadgrasp.cli._common import progress_bar

    with progress_bar(0, "render", unit="scene") as bar:  # capsys' stderr is not a terminal
        bar(0, 3)  # the job announcing its total: nothing done yet
        bar(1, 3)
        bar(1, 3, "again")  # the same count: no new line
        bar(3, 3, "done")
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2 and lines[0].startswith("render: 1/3 scene, ") and lines[1].endswith(", done")
    with progress_bar(0, "render", enabled=False) as bar:  # --json: nothing
        bar(1, 3)
    assert capsys.readouterr().err == ""


def test_earlier_cli_forms_map_to_todays_grammar_with_a_deprecation_line(capsys):
    from cadgrasp.cli.main import current_grammar

    assert current_grammar(["ibs", "D", "--views", "all"])[0] == ["ibs", "label", "D", "--views", "all"]
    new, line = current_grammar(["ibs", "D", "--json", "show", "--out", "x.png"])
    assert new == ["ibs", "show", "D", "--out", "x.png", "--json"] and "ibs show D" in line
    new, line = current_grammar(["eval", "--scene=s.json", "--mode", "strict", "--grasps", "g.npz"])
    assert new == ["eval", "s.json", "g.npz", "--mode", "strict"] and "eval SCENE GRASPS" in line
    for today in (["ibs", "label", "D"], ["ibs", "show", "D", "--out", "x"], ["eval", "s", "g"], ["ibs", "--help"]):
        assert current_grammar(today) == (today, None)
    assert main(["eval", "--scene", str(BOX_SCENE), "--grasps", str(BOX_GRASPS["leap"]), "--json"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["n"] == 1 and out.err.count("\n") == 1 and "deprecated" in out.err
