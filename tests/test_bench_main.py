"""`cadgrasp bench main|ablation|runtime` on a tiny dataset: one loose box scene with stored grasps and one dense
box scene without, tiny model and optimizer settings (the shipped weights)."""

import argparse
import dataclasses
import json
import re

import numpy as np
import pytest
import torch

from cadgrasp.bench.main.bench import (
    STAGE_KEYS,
    MainBenchConfig,
    ablation_variants,
    part_threads,
    runtime_table,
    summarize,
    thumb_joints,
)
from cadgrasp.bench.main.parts import PART_THREADS
from cadgrasp.bench.main.report import PAPER
from cadgrasp.bench.main.rows import ROWS, OneIBSPerView, choose_ibs
from cadgrasp.cli.main import build_parser, main
from cadgrasp.errors import ConfigError, InputError
from cadgrasp.examples import BOX_SCENE
from cadgrasp.formats import load_scene
from cadgrasp.pipeline import GraspPipeline, PipelineConfig
from cadgrasp.stage1 import OracleStage1
from cadgrasp.stage2 import OptimizerConfig
from cadgrasp.stage2.inputs import prepare_inputs
from conftest import BENCH_TINY, write_bench_dataset

TINY = [*BENCH_TINY, "--seeds", "2"]
MODES = ("protocol", "strict")


@pytest.fixture(scope="module")
def data(tmp_path_factory, turned_box_grasps):
    return write_bench_dataset(tmp_path_factory.mktemp("bench_main"), turned_box_grasps)


def _bench(bench: str, data, tmp_path_factory, *extra: str) -> tuple[dict, object]:
    """One quick ``bench <bench>`` run with a run folder; the JSON it printed and the folder."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("run") / f"{bench}_quick"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["bench", bench, str(data), *TINY, *extra, "--json", "--out", str(out)]) == 0
    return json.loads(buf.getvalue()), out


@pytest.fixture(scope="module")
def run(data, tmp_path_factory):
    return _bench("main", data, tmp_path_factory)


@pytest.fixture(scope="module")
def ablation(data, tmp_path_factory):
    # its default: the dense scenes; two IBS candidates per view, so the choice among them is exercised
    return _bench("ablation", data, tmp_path_factory, "--seeds", "1", "--wrist-top-k", "2")


@pytest.fixture(scope="module")
def runtime(data, tmp_path_factory):
    return _bench("runtime", data, tmp_path_factory, "--seeds", "1")


def _check_rate(v: dict, recs: list[dict], where) -> None:
    """A results entry against the records it pools: documented keys, rate = successes / grasps in [0, 1]."""
    assert {"success_rate", "n_grasps", "std_over_seeds", "n_success", "views", "views_without_grasp"} <= set(v)
    made = [g for g in recs if g["grasp"]]
    assert v["views"] == len(recs) and v["n_grasps"] == len(made) and v["views_without_grasp"] == len(recs) - len(made)
    if not made:
        assert v["success_rate"] is None and v["note"], where
        return
    assert v["n_success"] == sum(g["success"][where[1]] for g in made), where
    assert 0.0 <= v["success_rate"] <= 1.0 and v["success_rate"] == pytest.approx(v["n_success"] / v["n_grasps"])


def _check_ibs_choice(g: dict) -> None:
    """A record of an IBS row optimized the one IBS the official rule names (``choose_ibs``), or none."""
    ibs = g["ibs"]
    if ibs["rule"] == "best_fc":
        valid = [i for i, ok in enumerate(ibs["valid"]) if ok]
        best = max(valid, key=lambda i: ibs["fc_score"][i]) if valid else None
        assert ibs["chosen"] == best, ibs
    else:  # "first": nothing scored, candidate 0
        assert ibs["fc_score"] == [None] * ibs["candidates"] and ibs["chosen"] in (0, None), ibs
    assert g["grasp"] == (ibs["chosen"] is not None), g


@pytest.mark.slow
def test_main_quick_json_has_the_documented_keys(run):
    r, _ = run
    assert r["effective"]["torch_threads"] == 1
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
    assert r["effective"]["evaluator"]["strict"]["wrist_stiffness_n_m"] == 800.0  # what judged the grasps
    assert {m["sha256"] for m in r["models"].values()} and r["weights_note"]
    assert len(r["data"]["scenes_and_grasps_sha256"]) == 64 and "revision" in r["code"]
    assert set(r["thumb_diversity"]["one_stage"]["joints"]) == {"th_cmc", "th_axl", "th_mcp", "th_ipl"}


def test_ahead_of_one_stage_is_strictly_ahead_in_every_cell(run):
    from cadgrasp.bench.main.bench import ahead_of_one_stage

    def res(pairs):
        return {
            d: {m: {"cadgrasp": {"success_rate": a}, "one_stage": {"success_rate": b}} for m, (a, b) in modes.items()}
            for d, modes in pairs.items()
        }

    ahead = {"dense": {"protocol": (0.5, 0.2), "strict": (0.4, 0.1)}, "loose": {"protocol": (0.3, 0.29)}}
    assert ahead_of_one_stage(res(ahead))["met"] is True
    tie = {"dense": {"protocol": (0.5, 0.2), "strict": (0.2, 0.2)}}  # equal is not ahead
    g = ahead_of_one_stage(res(tie))
    assert g["met"] is False and g["cells"]["dense"]["strict"]["ahead"] is False
    assert ahead_of_one_stage(res({"dense": {"protocol": (None, 0.2)}}))["met"] is None  # no grasp: no verdict
    r, _ = run
    assert r["goals"]["ahead_of_one_stage"] == ahead_of_one_stage(r["results"])


def test_main_ibs_rows_optimize_the_valid_ibs_with_the_largest_q(run):
    _, out = run
    grasps = json.loads((out / "main_grasps.json").read_text())
    ibs_rows = [g for g in grasps if g["row"] in ("cadgrasp", "oracle") and g["ibs"] is not None]
    assert {g["row"] for g in ibs_rows} == {"cadgrasp", "oracle"}
    for g in ibs_rows:
        assert g["ibs"]["rule"] == "best_fc"
        _check_ibs_choice(g)
    cad = [g for g in ibs_rows if g["row"] == "cadgrasp"]
    for g in cad:  # --wrist-top-k 1: one candidate per round; another round only while none passed the filter
        rec = g["ibs"]
        assert rec["candidates"] == rec["rounds"] and 1 <= rec["rounds"] <= PipelineConfig().ibs_rounds
        assert not any(rec["valid"][:-1])
        assert rec["valid"][-1] or rec["rounds"] == PipelineConfig().ibs_rounds
    assert all(g["ibs"] is None for g in grasps if g["row"] == "one_stage")


@pytest.mark.slow
def test_ablation_quick_json_tables_and_per_view_choice(ablation):
    r, out = ablation
    variants = ["full", "no_ibs_ranking", "no_grasp_ranking_k1", "no_decomposition"]
    assert r["effective"]["rows"] == variants and r["config"]["densities"] == ["dense"]
    assert set(r["results"]) == {"dense"} and set(r["results"]["dense"]) == set(MODES)
    grasps = json.loads((out / "ablation_grasps.json").read_text())
    assert len(grasps) == 1 * 1 * 1 * 4  # dense scenes x views x seeds x variants
    for mode in MODES:
        for v in variants:
            _check_rate(r["results"]["dense"][mode][v], [g for g in grasps if g["row"] == v], ("dense", mode, v))
    for g in grasps:
        _check_ibs_choice(g)
        assert g["ibs"]["rule"] == ("first" if g["row"] == "no_ibs_ranking" else "best_fc")
    # the switches of stage 2 share the stage-1 output and the IBS choice of the full pipeline
    assert all(g["ibs"]["candidates"] == 2 for g in grasps)
    same = [g["ibs"] for g in grasps if g["row"] != "no_ibs_ranking"]
    assert len(same) == 3 and all(x == same[0] for x in same), same
    md = (out / "ablation.md").read_text()
    assert "| variant | dense |" in md and "The paper's Table 3" in md and "no_ibs_ranking" in md
    assert "protocol mode" in md and "strict mode" in md and "86.5" in md
    assert (
        "first IBS candidate" in r["switches"]
        and json.loads((out / "ablation.json").read_text())["results"] == r["results"]
    )


@pytest.mark.slow
def test_runtime_quick_json_has_the_stages_beside_the_papers(runtime):
    r, out = runtime
    assert set(r["runtime"]) == {"cadgrasp", "one_stage"} and r["effective"]["seeds"] == [0]
    assert r["paper"]["runtime_s_per_grasp"] == PAPER["runtime_s_per_grasp"]
    grasps = json.loads((out / "runtime_grasps.json").read_text())
    assert not any("success" in g for g in grasps)  # no simulation
    stages = ["wrist_pose_estimation", "ibs_generation", "ibs_ranking", "optimization", "total"]
    for row, v in r["runtime"].items():
        recs = [g for g in grasps if g["row"] == row]
        assert v["views"] == len(recs) == 2 and v["grasps"] == sum(g["grasp"] for g in recs)
        pv = v["s_per_view"]
        assert {"wrist_pose_estimation", "total"} <= set(pv) and all(x >= 0 for x in pv.values())
        if row == "cadgrasp":
            assert set(stages) <= set(pv)
            # the stages lie inside the total: the force-closure ranking is counted once
            parts = [pv[k] for k in STAGE_KEYS if k != "total"]
            assert sum(parts) <= pv["total"] * (1 + 1e-9) + 1e-9 and pv["ibs_ranking"] > 0
        for k, x in v["s_per_grasp"].items():
            assert x == pytest.approx(pv[k] * v["views"] / v["grasps"])
    assert r["runtime"]["one_stage"]["grasps"] == 2  # one argmax per view
    assert r["effective"]["torch_threads"] == torch.get_num_threads()  # what a predict call gets, not main's one
    md = (out / "runtime.md").read_text()
    assert "Seconds per returned grasp per stage" in md and "| row | " + " | ".join(stages) + " |" in md
    assert "| paper (one NVIDIA RTX 4090, mean of 50 runs) | 1.38 | 1.39 | 0.71 | 3.03 | 6.51 |" in md


def test_run_folder_holds_json_markdown_and_pictures(run):
    r, out = run
    md = (out / "main.md").read_text()
    assert "| row | dense | random | loose |" in md and "paper: cadgrasp (another benchmark)" in md
    assert "protocol mode" in md and "strict mode" in md and "Seconds per returned grasp" in md
    grasps = json.loads((out / "main_grasps.json").read_text())
    assert len(grasps) == 2 * 1 * 2 * 3  # scenes x views x seeds x rows, one record per view even without a grasp
    made = [g for g in grasps if g["grasp"]]
    assert made and all(set(g["success"]) == set(MODES) and "penetration_mm" in g for g in made)
    # the strict rule before the grasp-pose checks beside today's, and the judge's own figures, per grasp and row
    assert all(isinstance(g["success_strict_before"], bool) and g["self_penetration_mm"] >= 0 for g in made)
    for row, j in r["judge"].items():
        mine = [g for g in made if g["row"] == row]
        assert j["n"] == len(mine)
        if mine:
            assert j["success_strict_before"] == pytest.approx(np.mean([g["success_strict_before"] for g in mine]))
            assert j["grasp_penetration_mm"]["p90"] >= j["grasp_penetration_mm"]["median"] >= 0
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
    with pytest.raises(ConfigError, match="runtime_threads"):
        MainBenchConfig(runtime_threads=0)
    # scenes of main and ablation are made with one thread (machine-independent verdicts); runtime with the cores
    assert part_threads("main", c) == part_threads("ablation", c) == PART_THREADS == 1
    assert part_threads("runtime", c) == torch.get_num_threads()
    assert part_threads("runtime", MainBenchConfig(runtime_threads=3)) == 3
    assert part_threads("main", MainBenchConfig(runtime_threads=3)) == 1
    assert thumb_joints("leap") == [12, 13, 14, 15]  # th_cmc, th_axl, th_mcp, th_ipl


# ------------------------------------------------------------------------- the per-view selection, by hand
@pytest.fixture(scope="module")
def box_candidates(turned_box_grasps):
    """Three real IBS candidates (ground truth of turned box grasps against the complete scene), unranked."""
    return OracleStage1(load_scene(BOX_SCENE), turned_box_grasps.subset(np.arange(3)), "complete").propose(None)


def _ranked(cands, valid, q):
    import dataclasses

    return [
        dataclasses.replace(c, valid=ok, fc_score=s, kept_other=c.ibs.other, kept_thumb=c.ibs.thumb)
        for c, ok, s in zip(cands, valid, q)
    ]


class _Fixed:
    """A stage 1 that proposes the same candidates every time."""

    def __init__(self, cands):
        self.cands, self.cfg, self.last_timings = cands, None, {}

    def propose(self, observation):
        return list(self.cands)


class _Rounded(_Fixed):
    """A stage 1 with rounds: round r proposes ``rounds[r]`` (lists of ranked candidates)."""

    def __init__(self, rounds):
        super().__init__(rounds[0])
        self.rounds, self.asked = rounds, []

    def propose_round(self, observation, r):
        self.asked.append(r)
        return list(self.rounds[r]) if r < len(self.rounds) else []


@pytest.mark.slow
def test_one_ibs_per_view_asks_for_another_round_while_none_is_valid(box_candidates):
    """With ``rounds`` > 1 a view whose round-0 IBS all fail gets the next round's; the choice is the best valid one
    over the rounds proposed, and the record says how many were."""
    bad = _ranked(box_candidates[:2], [False, False], [0.6, 0.5])
    good = _ranked(box_candidates[2:], [True], [0.8])
    s1 = OneIBSPerView(_Rounded([bad, good, bad]), "best_fc", rounds=3)
    (c,) = s1.propose(None)
    assert c.ibs is box_candidates[2].ibs and s1.inner.asked == [0, 1]
    assert s1.record["chosen"] == 2 and s1.record["rounds"] == 2 and s1.record["candidates"] == 3
    one = OneIBSPerView(_Rounded([bad, good]), "best_fc")  # the official one round
    assert one.propose(None) == [] and one.inner.asked == [0] and one.record["rounds"] == 1
    first = OneIBSPerView(_Rounded([bad, good]), "first", rounds=3)  # w/o IBS ranking: no rounds
    assert len(first.propose(None)) == 1 and first.inner.asked == []
    with pytest.raises(ConfigError, match="rounds"):
        OneIBSPerView(_Fixed(bad), "best_fc", rounds=0)


def test_choose_ibs_takes_the_valid_candidate_with_the_largest_q(box_candidates):
    c = _ranked(box_candidates, [False, True, True], [0.9, 0.6, 0.6])
    assert choose_ibs(c, "best_fc") == 1  # 0 scores higher but fails the filter; 1 and 2 tie: the first
    assert choose_ibs(_ranked(box_candidates, [True, False, True], [0.2, 0.9, 0.5]), "best_fc") == 2
    assert choose_ibs(c, "first") == 0
    assert choose_ibs(_ranked(box_candidates, [False] * 3, [-np.inf] * 3), "best_fc") is None
    assert choose_ibs([], "best_fc") is None and choose_ibs([], "first") is None
    with pytest.raises(InputError, match="ranked"):
        choose_ibs(box_candidates, "best_fc")
    with pytest.raises(ConfigError, match="rule"):
        choose_ibs(c, "random")


def test_one_ibs_per_view_then_the_best_of_k_particles(box_candidates):
    """Stage 2 optimizes only the chosen IBS, and its grasp is the lowest-energy one of its k particles."""
    cfg = PipelineConfig(optimizer=OptimizerConfig(iterations=4, particles=3))
    cands = _ranked(box_candidates, [True, False, True], [0.1, 0.9, 0.7])
    s1 = OneIBSPerView(_Fixed(cands), "best_fc")
    res = GraspPipeline("leap", s1, cfg).run(None)
    assert len(res.grasps) == 1 and s1.record["chosen"] == 2 and s1.why is None
    assert s1.record["fc_score"] == [0.1, 0.9, 0.7] and s1.record["valid"] == [True, False, True]
    np.testing.assert_allclose(res.grasps.point[0], cands[2].ibs.T_table_ibs[:3, 3])
    pipe = GraspPipeline("leap", None, cfg)
    alone = pipe.optimizer.optimize(prepare_inputs([cands[2]], cfg.inputs))
    assert alone.all_energy.shape == (1, 3)
    assert res.energy[0] == pytest.approx(alone.all_energy.min(), rel=1e-5)
    # no valid candidate: no IBS reaches stage 2, the view makes no grasp and says why
    none = OneIBSPerView(_Fixed(_ranked(box_candidates, [False] * 3, [-np.inf] * 3)), "best_fc")
    assert len(GraspPipeline("leap", none, cfg).run(None).grasps) == 0 and "0 valid of 3" in none.why
    # "first" (w/o IBS ranking): candidate 0 unscored, optimized only by a pipeline that keeps unscored IBS
    first = OneIBSPerView(_Fixed(box_candidates), "first")
    (c0,) = first.propose(None)
    assert c0.ibs is box_candidates[0].ibs and c0.kept_other is None and c0.fc_score is None
    assert first.record == {
        "rule": "first",
        "candidates": 3,
        "fc_score": [None] * 3,
        "valid": [None] * 3,
        "chosen": 0,
        "rounds": 1,
    }
    kept = GraspPipeline("leap", first, PipelineConfig(optimizer=cfg.optimizer, skip_invalid=False)).run(None)
    assert len(kept.grasps) == 1 and len(GraspPipeline("leap", first, cfg).run(None).grasps) == 0
    # a first IBS too thin for stage 2 gives no grasp and says so; no candidate at all, likewise
    import dataclasses

    thin = dataclasses.replace(
        box_candidates[0], ibs=dataclasses.replace(box_candidates[0].ibs, occupancy=np.arange(3))
    )
    first = OneIBSPerView(_Fixed([thin, *box_candidates[1:]]), "first")
    assert first.propose(None) == [] and "3 surface voxels" in first.why and first.record["chosen"] is None
    empty = OneIBSPerView(_Fixed([]), "first")
    assert empty.propose(None) == [] and empty.why == "stage 1 proposed no IBS"


def test_ablation_variants_switch_one_thing_each():
    p = PipelineConfig(optimizer=OptimizerConfig(particles=5))
    v = ablation_variants(p)
    assert list(v) == ["full", "no_ibs_ranking", "no_grasp_ranking_k1", "no_decomposition"]
    assert v["full"] == (p, "best_fc") and v["no_ibs_ranking"] == (p, "first")
    assert v["no_grasp_ranking_k1"][0].optimizer.particles == 1 and v["no_grasp_ranking_k1"][1] == "best_fc"
    assert v["no_decomposition"][0].optimizer.decomposition is False and v["no_decomposition"][1] == "best_fc"
    assert v["no_decomposition"][0].optimizer.particles == 5
    with_critic = ablation_variants(dataclasses.replace(p, critic="default"))
    assert list(with_critic)[-1] == "no_critic" and with_critic["no_critic"] == (p, "best_fc")


@pytest.mark.parametrize("bench", ["main", "ablation", "runtime"])
def test_every_flag_has_help_with_its_default(bench):
    p = build_parser()
    for name in ("bench", bench):
        sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
        p = sub.choices[name]
    for a in p._actions:
        if a.option_strings and a.option_strings != ["--json"] and not isinstance(a, argparse._HelpAction):
            assert a.help and re.search(r"\(default: [^)]+\)$", a.help), f"{a.option_strings}: {a.help!r}"


def test_runtime_table_checks_the_two_second_goal():
    def rec(row, grasp, total):
        return {"row": row, "grasp": grasp, "timings": {"total": total}}

    t = runtime_table(
        [rec("a", True, 1.5), rec("a", False, 2.4), rec("b", True, 2.0), rec("c", False, 1.0)], ["a", "b", "c"]
    )
    assert t["a"]["goal_s_per_grasp"] == 2.0 and t["a"]["s_per_grasp"]["total"] == pytest.approx(3.9)
    assert [t[r]["goal_met"] for r in "abc"] == [False, True, None]  # per returned grasp; no grasp: not measured
