"""End to end on the bundled box: OracleStage1 -> GraspPipeline -> evaluate, observed and complete clouds."""

import numpy as np
import pytest

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.ibs import FCConfig
from cadgrasp.pipeline import GraspPipeline, PipelineConfig
from cadgrasp.sim_eval import EvalConfig, evaluate_grasps, legacy_rules
from cadgrasp.stage1 import OracleStage1, OracleViewConfig, Stage1, oracle_view
from cadgrasp.stage2 import OptimizerConfig
from cadgrasp.structures import RankedGrasps, WristPoseCandidates

FAST = OracleViewConfig(width=320, height=240)


@pytest.fixture(scope="module")
def view(box_scene):
    return oracle_view(box_scene, ["box"], FAST)


@pytest.fixture(scope="module")
def stage1(box_scene, box_grasps):
    return OracleStage1(box_scene, box_grasps["leap"], "observed")


def test_oracle_view_sees_the_target_and_is_seeded(box_scene, view):
    assert view.target_pixels["box"] >= FAST.min_target_pixels
    obs = view.observation
    assert obs.points_table.shape == (FAST.cloud.n_points, 3) and obs.T_table_camera is not None
    on_box = obs.labels == 1  # label k + 1 is scene object k
    assert 0.01 < on_box.mean() < 0.9
    again = oracle_view(box_scene, ["box"], FAST)
    np.testing.assert_array_equal(again.observation.points_table, obs.points_table)
    with pytest.raises(InputError, match="not objects"):
        oracle_view(box_scene, ["mug"], FAST)


def test_the_partial_cloud_sees_only_one_side(box_scene, stage1, view):
    """The observed cloud is what one camera sees: the box's far side is missing, unlike the complete set."""
    obs_c = stage1.candidates("observed", view.observation)[0]
    full_c = stage1.candidates("complete")[0]
    assert obs_c.cloud_source == "observed" and full_c.cloud_source == "complete"
    box = box_scene.objects[0].position
    cam = view.observation.T_table_camera[:3, 3]
    away = box[:2] - cam[:2]
    away /= np.linalg.norm(away)

    def far_side(cloud):
        p = cloud[cloud[:, 2] > 0.01]  # above the table
        return np.mean((p[:, :2] - box[:2]) @ away > 0.015)

    assert far_side(obs_c.cloud) < 0.5 * far_side(full_c.cloud)


@pytest.mark.slow
def test_pipeline_end_to_end_on_both_sources(box_scene, box_grasps, stage1, view):
    assert isinstance(stage1, Stage1)
    wp = stage1.wrist_poses()
    assert isinstance(wp, WristPoseCandidates) and wp.frame == "table" and wp.rotation.shape == (1, 3, 3)
    np.testing.assert_allclose(wp.T_frame_ibs()[0], stage1.labels[0].T_table_ibs)
    pipe = GraspPipeline("leap", stage1, PipelineConfig())
    out = {}
    for source in ("observed", "complete"):
        stage1.cloud_source = source
        res = pipe.run(view.observation if source == "observed" else None)
        assert isinstance(res, RankedGrasps) and len(res) == 1 and res.candidate_index.tolist() == [0]
        assert set(res.timings) == {"stage1", "ibs_ranking", "inputs", "optimization"}
        assert all(t >= 0 for t in res.timings.values())
        cand = res.candidates[0]
        assert cand.cloud_source == source and cand.valid and cand.fc_score > 0.7
        assert set(cand.kept_other) <= set(cand.ibs.other) and len(cand.kept_thumb) == len(cand.ibs.thumb)
        assert res.grasps.score[0] == -res.energy[0]
        out[source] = res
        # stage 2's grasp holds; judged by the rule before the grasp-pose checks, which it does not pass yet
        # (test_stage2_grasp_passes_the_grasp_pose_checks)
        for cfg in (EvalConfig(), legacy_rules(EvalConfig(mode="strict"))):
            assert evaluate_grasps(box_scene, res.grasps, cfg).records[0].success, (source, cfg.mode)
    stage1.cloud_source = "observed"
    # both runs read the same ground-truth IBS; only the cloud differs
    a, b = (out[s].candidates[0].ibs for s in ("observed", "complete"))
    np.testing.assert_array_equal(a.occupancy, b.occupancy)


@pytest.mark.xfail(
    strict=True,
    reason="from one view stage 2 still sinks a fingertip 3-13 mm into the box (seeds 0-2; no finger crossing): "
    "the IBS normals on the box's unseen side are oriented by the partial cloud (docs/optimize.md); passes once not",
)
def test_stage2_grasp_passes_the_grasp_pose_checks(box_scene, stage1, view):
    pipe = GraspPipeline("leap", stage1, PipelineConfig(optimizer=OptimizerConfig(iterations=60)))
    res = pipe.run(view.observation)
    rec = evaluate_grasps(box_scene, res.grasps, EvalConfig(mode="strict")).records[0]
    assert rec.grasp_penetration_m <= 0.002 and rec.self_penetration_m <= 0.001 and rec.success, rec.reason


def test_ranked_grasps_are_sorted_and_map_back(box_scene, box_grasps, stage1, view):
    cands = stage1.candidates("observed", view.observation)
    pipe = GraspPipeline("leap", None, PipelineConfig(optimizer=OptimizerConfig(iterations=3, particles=2)))
    res = pipe.optimize(cands * 3)  # three copies: one batch, different random draws per copy
    assert np.all(np.diff(res.energy) >= 0) and sorted(res.candidate_index.tolist()) == [0, 1, 2]
    back = res.in_candidate_order()
    i = int(np.flatnonzero(res.candidate_index == 2)[0])
    np.testing.assert_array_equal(back.T_table_wrist[2], res.grasps.T_table_wrist[i])


def test_bad_stage1_inputs(box_scene, box_grasps, stage1):
    with pytest.raises(InputError, match="Observation"):
        stage1.candidates("observed", None)
    with pytest.raises(ConfigError, match="cloud_source"):
        OracleStage1(box_scene, box_grasps["leap"], "lidar")
    with pytest.raises(InputError, match="no stage 1"):
        GraspPipeline("leap", None, PipelineConfig(optimizer=OptimizerConfig(iterations=1))).run(None)
    with pytest.raises(ConfigError, match="device"):
        PipelineConfig(device="tpu")
    with pytest.raises(ConfigError, match="mu"):
        FCConfig(mu=-1.0)


def test_oracle_bars_are_issue_12s_numbers():
    from cadgrasp.bench.oracle import oracle_bars

    at = {"success_protocol": 0.90, "success_strict": 0.85}
    assert oracle_bars("leap", at, 200)["met"]
    assert not oracle_bars("leap", {**at, "success_strict": 0.849}, 200)["met"]
    assert not oracle_bars("leap", {**at, "success_protocol": 0.899}, 200)["met"]
    assert not oracle_bars("leap", at, 199)["met"]
    other = oracle_bars("allegro", {"success_protocol": 0.85, "success_strict": 0.0}, 200)
    assert other["met"] and "success_strict" not in other
    assert not oracle_bars("allegro", {"success_protocol": 0.849, "success_strict": 1.0}, 200)["met"]


def test_oracle_bars_are_judged_on_the_mean_over_stage2_seeds(monkeypatch):
    # one seed can land a rate on either side of a bar; the bars read the mean of the seeds' runs
    import cadgrasp.bench.oracle as oracle
    from cadgrasp.pipeline import PipelineConfig
    from cadgrasp.stage2 import OptimizerConfig

    rates = {3: (0.92, 0.86), 4: (0.87, 0.83), 5: (0.89, 0.84)}  # per seed: above both bars, then below them

    def fake_run(hand, cfg, cases, source, executor=None):
        p, s = rates[cfg.optimizer.seed]
        return {"success_protocol": p, "success_strict": s}, None

    monkeypatch.setattr(oracle, "_run_variant", fake_run)
    cfg = PipelineConfig(optimizer=OptimizerConfig(seed=3))
    first = fake_run("leap", cfg, [], "complete")[0]
    seeds = oracle._seed_runs("leap", cfg, [], "complete", first, 3)
    assert [x["seed"] for x in seeds["per_seed"]] == [3, 4, 5]
    assert seeds["mean"]["success_protocol"] == pytest.approx((0.92 + 0.87 + 0.89) / 3)
    assert seeds["mean"]["success_strict"] == pytest.approx((0.86 + 0.83 + 0.84) / 3)
    assert seeds["range"]["success_protocol"] == pytest.approx(0.05)
    assert oracle.oracle_bars("leap", first, 605)["met"]  # the first seed alone would pass
    assert not oracle.oracle_bars("leap", seeds["mean"], 605)["met"]  # the mean does not


@pytest.mark.slow
def test_force_closure_ranking_on_several_threads_is_the_one_thread_ranking(box_scene, box_grasps, view):
    # candidates scored at once (helper threads) get exactly the scores of one thread, in their order; ranked
    # candidates are kept as they are
    import dataclasses

    from cadgrasp.pipeline import rank_by_force_closure

    cands = OracleStage1(box_scene, box_grasps["leap"], "observed").propose(view.observation)
    cands = [dataclasses.replace(c, wrist_index=i) for i, c in enumerate(cands * 3)]  # several to share out
    fc = FCConfig()
    one = rank_by_force_closure(cands, fc, threads=1)
    for n in (2, 3):
        many = rank_by_force_closure(cands, fc, threads=n)
        assert [c.wrist_index for c in many] == list(range(len(cands)))
        for a, b in zip(one, many):
            assert (a.valid, a.fc_score) == (b.valid, b.fc_score)
            np.testing.assert_array_equal(a.kept_other, b.kept_other)
    assert rank_by_force_closure(one, fc, threads=2)[0] is one[0]  # already ranked: untouched


@pytest.mark.slow
def test_the_cover_self_penetration_term_uncrosses_stage_2s_fingers(box_scene, stage1, view):
    """``EnergyWeights.self_cover`` (off by default): stage 2 on the bundled box's IBS crosses two fingers by
    10-16 mm without it (seeds 0-2) and not at all with it at 10, and the grasp still lifts the box."""
    from cadgrasp.stage2.optimizer import EnergyWeights

    out = {}
    for w in (0.0, 10.0):
        cfg = PipelineConfig(optimizer=OptimizerConfig(iterations=100, weights=EnergyWeights(self_cover=w)))
        res = GraspPipeline("leap", stage1, cfg).run(view.observation)
        out[w] = evaluate_grasps(box_scene, res.grasps).records[0]
    assert out[0.0].self_penetration_m > 0.005 and out[10.0].self_penetration_m <= 0.001
    assert out[10.0].success


@pytest.mark.slow
def test_stage2_on_the_cover_penetrates_less(box_scene, stage1, view):
    """Both cover settings together (``self_cover`` 10, penetration points on the cover, penetration weight 3000)
    against the official optimizer on the bundled box's IBS: no crossed fingers and at least a third less penetration
    on the cover (4.5 -> 1.3-2.6 mm over seeds and views: around the judge's 2 mm, so strict success is not yet
    assured), and the grasp still lifts the box."""
    from cadgrasp.stage2.optimizer import EnergyWeights, SettleConfig, optimizer_before

    weights = EnergyWeights(self_cover=10.0, penetration=3000.0)
    no_settle = SettleConfig(iterations=0)
    out = {}
    for name, oc in (  # against the official optimizer, without the settling phase of today's defaults
        ("default", optimizer_before(OptimizerConfig(iterations=100))),
        ("cover", OptimizerConfig(iterations=100, cover_surface=True, weights=weights, settle=no_settle)),
    ):
        res = GraspPipeline("leap", stage1, PipelineConfig(optimizer=oc)).run(view.observation)
        out[name] = evaluate_grasps(box_scene, res.grasps).records[0]
    assert out["cover"].success and out["cover"].self_penetration_m <= 0.001
    assert out["cover"].grasp_penetration_m < 0.67 * out["default"].grasp_penetration_m
