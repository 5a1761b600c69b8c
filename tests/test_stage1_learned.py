"""The learned stage 1 with the shipped weights on a rendered view of the bundled box: candidates, frames,
determinism, timings, the pipeline end to end, bad input, and inputs built exactly as the training datasets."""

import dataclasses
import shutil

import numpy as np
import pytest
import torch

from cadgrasp.data.datasets import IBSGridConfig, IBSGridDataset, ViewCloudConfig, ViewCloudDataset
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.render import RenderConfig, render_scenes
from cadgrasp.errors import ConfigError, InputError
from cadgrasp.examples import BOX_SCENE
from cadgrasp.formats import save_grasps
from cadgrasp.formats.ibs import save_ibs
from cadgrasp.formats.views import load_view
from cadgrasp.ibs.frame import ibs_frame
from cadgrasp.kinematics.registry import get_hand
from cadgrasp.models.ibs_diffusion import IBSDiffusion, IBSDiffusionConfig
from cadgrasp.models.pretrained import MissingWeightsError
from cadgrasp.models.scene_net import SceneNet, SceneNetOutput
from cadgrasp.pipeline import GraspPipeline, PipelineConfig
from cadgrasp.stage1 import LearnedStage1, LearnedStage1Config, OracleViewConfig, RoundedStage1, Stage1, oracle_view
from cadgrasp.stage1.learned import TIMING_KEYS
from cadgrasp.stage2 import OptimizerConfig
from cadgrasp.structures import IBSCandidate, Observation, RankedGrasps, SparseIBS, WristPoseCandidates

# the shipped scene network was trained on 640 x 480 views: at 320 x 240 its seeds fall on the table
VIEW = OracleViewConfig(width=640, height=480)
SMALL = LearnedStage1Config(n_seeds=128, ibs_steps=2)


@pytest.fixture(scope="module")
def obs(box_scene):
    ov = oracle_view(box_scene, ["box"], VIEW)
    # view_to_observation does not record the image size yet: the range-image network needs it
    return dataclasses.replace(ov.observation, image_hw=(ov.view.height, ov.view.width))


@pytest.fixture(scope="module")
def stage1():
    return LearnedStage1.from_pretrained(config=SMALL)


@pytest.fixture(scope="module")
def proposed(stage1, obs):
    return stage1.propose(obs), dict(stage1.last_timings)


@pytest.mark.slow
def test_propose_gives_top_k_candidates_in_the_observed_frame(stage1, obs, proposed):
    cands, timings = proposed
    assert isinstance(stage1, Stage1)
    assert len(cands) == SMALL.wrist_top_k == 5
    assert [c.wrist_index for c in cands] == list(range(5))
    on_object = obs.points_table[obs.labels > 0].astype(np.float64)
    for c in cands:
        assert isinstance(c, IBSCandidate) and c.cloud_source == "observed" and not c.ranked
        np.testing.assert_array_equal(c.cloud, obs.points_table.astype(np.float64))
        np.testing.assert_array_equal(c.viewpoint, obs.T_table_camera[:3, 3])  # the camera centre, table frame
        T = c.ibs.T_table_ibs
        assert T.shape == (4, 4) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
        assert np.linalg.det(T[:3, :3]) > 0 and np.array_equal(T[3], [0, 0, 0, 1])
        # the IBS origin is a seed: an observed point, on the box (the scene network's objectness)
        assert np.linalg.norm(obs.points_table - T[:3, 3], axis=1).min() < 1e-6
        assert np.linalg.norm(on_object - T[:3, 3], axis=1).min() < 0.03
        R = c.ibs.resolution
        for idx in (c.ibs.occupancy, c.ibs.other, c.ibs.thumb):
            assert idx.dtype == np.int64 and (len(idx) == 0 or 0 <= idx.min() <= idx.max() < R**3)
        assert not set(c.ibs.other) & set(c.ibs.thumb)
    assert set(timings) == set(TIMING_KEYS) and all(t > 0 for t in timings.values())


def test_wrist_poses_are_the_ranked_samples_in_the_table_frame(stage1, obs, proposed):
    wp = stage1.wrist_poses(obs)
    assert isinstance(wp, WristPoseCandidates) and wp.frame == "table" and len(wp) == 5
    np.testing.assert_array_equal(wp.T_frame_ibs(), np.stack([c.ibs.T_table_ibs for c in proposed[0]]))
    assert np.all(np.diff(wp.score) <= 0)
    np.testing.assert_array_equal(wp.point, obs.points_table[wp.seed_index].astype(np.float64))
    s = stage1.sample_wrists(obs)
    assert len(s) == SMALL.n_seeds and np.all(np.diff(s.score) <= 0)
    np.testing.assert_allclose(s.score, s.log_prob + SMALL.graspness_scale * s.graspness, atol=1e-4)  # fp32
    assert s.joints.shape == (SMALL.n_seeds, 16) and np.isfinite(s.joints).all()
    T = s.T_table_wrist("leap")
    assert T.shape == (SMALL.n_seeds, 4, 4)
    np.testing.assert_allclose(T[:, :3, :3], s.rotation, atol=1e-12)  # LEAP: palm frame = root frame
    # the sampled wrist sits a hand's length from its seed (the camera -> table move applied to both)
    assert np.median(np.linalg.norm(s.wrist_translation - s.point, axis=1)) < 0.25
    with pytest.raises(InputError, match="joints"):
        dataclasses.replace(s.top(1), joints=np.zeros((1, 3))).T_table_wrist("leap")
    assert set(stage1.last_timings) == {"scene_network", "wrist_sampling"}


def test_same_seed_same_candidates_other_seed_other(stage1, obs, proposed):
    again = stage1.propose(obs)
    for a, b in zip(proposed[0], again, strict=True):
        np.testing.assert_array_equal(a.ibs.T_table_ibs, b.ibs.T_table_ibs)
        for k in ("occupancy", "other", "thumb"):
            np.testing.assert_array_equal(getattr(a.ibs, k), getattr(b.ibs, k))
    other = LearnedStage1(stage1.scene_net, stage1.wrist, stage1.ibs, dataclasses.replace(SMALL, seed=1, wrist_top_k=1))
    c = other.propose(obs)
    assert len(c) == 1
    assert not np.array_equal(c[0].ibs.T_table_ibs, proposed[0][0].ibs.T_table_ibs)


def test_pipeline_end_to_end(stage1, obs):
    fast = LearnedStage1(stage1.scene_net, stage1.wrist, stage1.ibs, dataclasses.replace(SMALL, wrist_top_k=2))
    one = PipelineConfig(optimizer=OptimizerConfig(iterations=5, particles=2), ibs_rounds=1)
    pipe = GraspPipeline("leap", fast, one)
    res = pipe.run(obs)
    assert isinstance(res, RankedGrasps) and len(res.candidates) == 2
    assert all(c.ranked for c in res.candidates)
    assert len(res) + len(res.skipped) == 2
    assert res.grasps.T_table_wrist.shape == (len(res), 4, 4) and np.isfinite(res.grasps.q).all()
    assert {"stage1", "ibs_ranking"} <= set(res.timings)
    assert res.timings["stage1"] >= sum(fast.last_timings.values()) * 0.99


def test_ibs_per_wrist_and_ode_sampler(stage1, obs):
    cfg = dataclasses.replace(SMALL, n_seeds=16, wrist_top_k=2, ibs_per_wrist=2, wrist_sampler="ode", wrist_steps=20)
    c = LearnedStage1(stage1.scene_net, stage1.wrist, stage1.ibs, cfg).propose(obs)
    assert [x.wrist_index for x in c] == [0, 0, 1, 1]
    np.testing.assert_array_equal(c[0].ibs.T_table_ibs, c[1].ibs.T_table_ibs)
    assert not np.array_equal(c[0].ibs.occupancy, c[1].ibs.occupancy) or not np.array_equal(
        c[0].ibs.other, c[1].ibs.other
    )  # two samples of one condition differ in their noise


def test_bad_observations_name_the_fix(stage1, obs):
    with pytest.raises(InputError, match="Observation"):
        stage1.propose(None)
    with pytest.raises(InputError, match="N >= 1"):
        stage1.propose(Observation(np.zeros((0, 3), np.float32), obs.T_table_camera, pixel_index=np.zeros(0, np.int64)))
    bad = obs.points_table.copy()
    bad[3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        stage1.propose(dataclasses.replace(obs, points_table=bad))
    with pytest.raises(InputError, match="pixel_index.*range-image"):
        stage1.propose(dataclasses.replace(obs, pixel_index=None))
    with pytest.raises(InputError, match="image_hw"):
        stage1.propose(dataclasses.replace(obs, image_hw=None))
    with pytest.raises(InputError, match="must lie in"):
        stage1.propose(dataclasses.replace(obs, image_hw=(10, 10)))
    with pytest.raises(InputError, match="camera pose"):
        stage1.propose(dataclasses.replace(obs, T_table_camera=None))


def test_config_and_weights_errors(stage1, tmp_path):
    for kw in (
        {"n_seeds": 0},
        {"wrist_top_k": 2000},
        {"wrist_sampler": "sde"},
        {"ibs_sampler": "ddim"},
        {"ibs_steps": 0},
        {"device": "tpu"},
        {"graspness_scale": float("nan")},
    ):
        with pytest.raises(ConfigError):
            LearnedStage1Config(**kw)
    with pytest.raises(ConfigError, match="single_pass"):
        LearnedStage1(stage1.scene_net, stage1.wrist, stage1.ibs, LearnedStage1Config(ibs_sampler="single_pass"))
    no_prior = IBSDiffusion(IBSDiffusionConfig(base_channels=4))
    with pytest.raises(ConfigError, match="hand prior"):
        LearnedStage1(stage1.scene_net, stage1.wrist, no_prior, LearnedStage1Config(ibs_sampler="template"))
    with pytest.raises(MissingWeightsError, match="ibs="):
        LearnedStage1.from_pretrained(ibs=tmp_path / "nothing")
    with pytest.raises(InputError, match="trained on the scene network"):
        other = tmp_path / "scene_copy"
        stage1.scene_net.save_pretrained(other)
        LearnedStage1.from_pretrained(scene=other)
    assert isinstance(LearnedStage1.from_pretrained(scene="recorded", config=SMALL), LearnedStage1)


# ------------------------------------------------------------------------ inputs as the training datasets build them
N = 3000


@pytest.fixture(scope="module")
def root(tmp_path_factory, turned_box_grasps):
    r = tmp_path_factory.mktemp("ds_learned")
    shutil.copy(BOX_SCENE, r / "box_scene.json")
    save_grasps(turned_box_grasps, DatasetLayout(r).grasps("box_scene"))
    render_scenes(r, RenderConfig(views=1, size=(160, 120), backend="raycast"))
    # ground-truth IBS frames of the four grasps; the voxel sets do not enter the condition, so any will do
    g = turned_box_grasps
    T = ibs_frame(g.T_table_wrist, g.point, get_hand("leap"))
    some = np.arange(0, 64000, 97, dtype=np.int64)
    items = [SparseIBS(some, some[:5], some[5:9], T[i], grasp_index=i, scene="box_scene") for i in range(len(g))]
    save_ibs(DatasetLayout(r).ibs("box_scene"), items)
    return r


def test_condition_grids_equal_the_training_dataset(stage1, root):
    ds = IBSGridDataset(root, IBSGridConfig(n_points=N, ibs_per_item=4))
    s, cloud = ds.sample(0, 0), ds.cloud(0, 0)
    ibs = ds.scene_ibs(ds.items[0].scene)
    T = np.stack([ibs[i].T_table_ibs for i in s["ibs_index"].tolist()])  # float64 frames (the sample's are fp32)
    same = LearnedStage1(stage1.scene_net, stage1.wrist, stage1.ibs, dataclasses.replace(SMALL, ibs_points=N))
    cond = same.condition_grids(cloud, T)
    assert cond.shape == (4, 1, 40, 40, 40) and cond.sum() > 0
    np.testing.assert_array_equal(cond, s["condition"].numpy())
    # fewer points than the cloud holds: a subset of the same voxels
    fewer = LearnedStage1(stage1.scene_net, stage1.wrist, stage1.ibs, dataclasses.replace(SMALL, ibs_points=N // 4))
    sub = fewer.condition_grids(cloud, T)
    assert np.all(sub <= cond) and 0 < sub.sum() < cond.sum()


def test_scene_inputs_equal_the_training_dataset(stage1, root):
    ds = ViewCloudDataset(root, ViewCloudConfig(n_points=N, augment=False, labels=False))
    arrays, _ = ds.sample_arrays(0, 0)
    view = load_view(DatasetLayout(root).view("box_scene", 0))
    T = view.T_table_camera
    pts = arrays["points"].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    obs = Observation(pts.astype(np.float32), T, pixel_index=arrays["pixel_index"], image_hw=(view.height, view.width))
    rows, inp = stage1.scene_inputs(obs)
    assert rows.tolist() == list(range(N))  # fewer points than the scene network's 20,000: all of them
    np.testing.assert_allclose(inp["points"], arrays["points"], atol=2e-6)  # camera' = camera at inference
    np.testing.assert_array_equal(inp["pixel_index"], arrays["pixel_index"])
    np.testing.assert_array_equal(inp["image_hw"], arrays["image_hw"])
    capped = LearnedStage1(stage1.scene_net, stage1.wrist, stage1.ibs, dataclasses.replace(SMALL, scene_points=100))
    rows, inp = capped.scene_inputs(obs)
    assert len(rows) == 100 == len(np.unique(rows)) and inp["points"].shape == (100, 3)


class _EverythingGraspable(SceneNet):
    """A scene network that calls every point a graspable object: seeds then come from the whole cloud, table top
    included, unless the height rule removes them (the shipped network no longer seeds the table of this view)."""

    def forward(self, *args, **kwargs):
        out = super().forward(*args, **kwargs)
        logits = torch.zeros_like(out.objectness_logits)
        logits[..., 1] = 10.0
        return SceneNetOutput(out.features, logits, torch.zeros_like(out.graspness))


def test_no_seed_on_the_table_top(obs, stage1):
    """Seeds come from points above the table plane only (``min_seed_height_m``); without the rule a scene
    network that takes the table for an object seeds it (so the test can fail)."""
    bad = _EverythingGraspable(stage1.scene_net.config)
    bad.load_state_dict(stage1.scene_net.state_dict())
    bad.eval()
    on = LearnedStage1(bad, stage1.wrist, stage1.ibs, SMALL).sample_wrists(obs)
    assert on.point[:, 2].min() >= SMALL.min_seed_height_m
    off = LearnedStage1(bad, stage1.wrist, stage1.ibs, dataclasses.replace(SMALL, min_seed_height_m=None))
    assert off.sample_wrists(obs).point[:, 2].min() < SMALL.min_seed_height_m
    shipped = LearnedStage1.from_pretrained(config=SMALL).sample_wrists(obs)
    assert shipped.point[:, 2].min() >= SMALL.min_seed_height_m
    with pytest.raises(ConfigError, match="min_seed_height_m"):
        LearnedStage1Config(min_seed_height_m=float("nan"))


def test_the_template_sampler_proposes_from_the_shipped_ibs_model(stage1, obs):
    cfg = dataclasses.replace(SMALL, ibs_sampler="template", ibs_steps=None)
    tpl = LearnedStage1(stage1.scene_net, stage1.wrist, stage1.ibs, cfg)
    a, b = tpl.propose(obs), tpl.propose(obs)
    assert len(a) == cfg.wrist_top_k and all(len(c.ibs.occupancy) > 0 for c in a)
    assert all(np.array_equal(x.ibs.occupancy, y.ibs.occupancy) for x, y in zip(a, b))  # seeded
    assert tpl.last_timings["ibs_generation"] > 0


def test_concurrent_ibs_samples_are_the_sequential_ones_at_the_same_threads(stage1, obs):
    """``ibs_workers`` = 2 on two torch threads: each candidate is sampled on one thread, and is the IBS that
    sampling it alone on one thread gives, whichever worker finishes first."""
    from cadgrasp.threads import torch_threads

    cfg = dataclasses.replace(SMALL, ibs_sampler="template", ibs_steps=None, ibs_workers=2)
    st = LearnedStage1(stage1.scene_net, stage1.wrist, stage1.ibs, cfg)
    with torch_threads(2):
        par = st.propose(obs)
    assert len(par) == SMALL.wrist_top_k
    T = np.stack([c.ibs.T_table_ibs for c in par])
    cond = torch.from_numpy(st.condition_grids(obs, T))
    with torch_threads(1):
        for j, c in enumerate(par):
            g = torch.Generator().manual_seed(st._seed("ibs", j))
            x0 = st.ibs.sample(cond[j : j + 1], sampler="template", generator=g)
            alone = st.ibs.to_sparse_ibs(x0, torch.from_numpy(T[j : j + 1]))[0]
            for k in ("occupancy", "other", "thumb"):
                np.testing.assert_array_equal(getattr(alone, k), getattr(c.ibs, k))
    with pytest.raises(ConfigError, match="ibs_workers"):
        LearnedStage1Config(ibs_workers=0)


@pytest.mark.slow
def test_later_rounds_are_the_next_wrist_poses_with_their_own_noise(stage1, obs, proposed):
    """Round r of ``propose_round`` is the IBS of the wrist poses ranked r K .. (r + 1) K - 1; round 0 is
    ``propose``; a later round reuses the round-0 wrist samples (no second scene-network pass) and candidate j
    (over all rounds) is the IBS that candidate j of one big round of 2 K wrist poses gets."""
    assert isinstance(stage1, RoundedStage1)
    r0 = stage1.propose_round(obs, 0)
    t0 = dict(stage1.last_timings)
    r1 = stage1.propose_round(obs, 1)
    t1 = dict(stage1.last_timings)
    K = SMALL.wrist_top_k
    assert [c.wrist_index for c in r1] == list(range(K, 2 * K))
    for a, b in zip(r0, proposed[0], strict=True):
        np.testing.assert_array_equal(a.ibs.occupancy, b.ibs.occupancy)
    s = stage1.sample_wrists(obs)
    np.testing.assert_array_equal(np.stack([c.ibs.T_table_ibs for c in r1]), s.slice(K, 2 * K).T_table_ibs())
    # the scene network and wrist sampler ran once; the IBS time adds up over the rounds
    assert t1["scene_network"] == t0["scene_network"] and t1["wrist_sampling"] == t0["wrist_sampling"]
    assert t1["ibs_generation"] > t0["ibs_generation"]
    big = LearnedStage1(stage1.scene_net, stage1.wrist, stage1.ibs, dataclasses.replace(SMALL, wrist_top_k=2 * K))
    both = big.propose(obs)
    for a, b in zip(r0 + r1, both, strict=True):
        for k in ("occupancy", "other", "thumb"):
            np.testing.assert_array_equal(getattr(a.ibs, k), getattr(b.ibs, k))
    # past the last wrist pose: nothing; a bad round index: a clear error
    assert len(stage1.propose_round(obs, SMALL.n_seeds // K)) == SMALL.n_seeds % K  # the last, short round
    assert stage1.propose_round(obs, -(-SMALL.n_seeds // K)) == []
    with pytest.raises(InputError, match="round_index"):
        stage1.propose_round(obs, -1)


@pytest.mark.slow
def test_scored_rounds_are_the_rounds_with_their_scores(stage1, obs):
    """``propose_round_scored`` on two workers scores each candidate as it is made: the candidates of
    ``propose_round`` with the scores ``score_candidate`` gives them afterwards, whichever worker scored them; the
    pipeline takes that path (``ScoringStage1``) and its ranking equals the score-after path's, with the seconds
    split between the stage-1 and ranking timings."""
    from cadgrasp.ibs.ranking import FCConfig, score_candidate
    from cadgrasp.pipeline import propose_ranked
    from cadgrasp.stage1 import ScoringStage1
    from cadgrasp.threads import torch_threads

    cfg = dataclasses.replace(SMALL, ibs_workers=2)
    st = LearnedStage1(stage1.scene_net, stage1.wrist, stage1.ibs, cfg)
    assert isinstance(st, ScoringStage1)
    fc = FCConfig()
    with torch_threads(2):
        plain = st.propose_round(obs, 1)
        scored, ranking_s = st.propose_round_scored(obs, 1, lambda c: score_candidate(c, fc))
        gen_s = st.last_timings["ibs_generation"]
    assert ranking_s >= 0 and gen_s > 0
    assert len(scored) == len(plain) == SMALL.wrist_top_k and all(c.ranked for c in scored)
    for a, b in zip(plain, scored, strict=True):
        ref = score_candidate(a, fc)
        assert (b.fc_score, b.valid, b.wrist_index) == (ref.fc_score, ref.valid, ref.wrist_index)
        np.testing.assert_array_equal(b.kept_other, ref.kept_other)
        for k in ("occupancy", "other", "thumb"):
            np.testing.assert_array_equal(getattr(a.ibs, k), getattr(b.ibs, k))
    # one worker (or a GPU): the candidates come back unranked, for the pipeline to rank
    one = LearnedStage1(stage1.scene_net, stage1.wrist, stage1.ibs, dataclasses.replace(SMALL, ibs_workers=1))
    cands, s1 = one.propose_round_scored(obs, 0, lambda c: score_candidate(c, fc))
    assert s1 == 0.0 and not any(c.ranked for c in cands)

    class _NotScoring:  # the same stage 1 seen through the plain rounded interface
        def __init__(self, inner):
            self.inner = inner

        def propose(self, o):
            return self.inner.propose(o)

        def propose_round(self, o, r):
            return self.inner.propose_round(o, r)

    with torch_threads(2):
        a, ta, na = propose_ranked(st, obs, 3, fc)
        b, tb, nb = propose_ranked(_NotScoring(st), obs, 3, fc)
    assert na == nb and [c.fc_score for c in a] == [c.fc_score for c in b]
    assert [c.valid for c in a] == [c.valid for c in b]
    assert all(t["stage1"] > 0 and t["ibs_ranking"] > 0 for t in (ta, tb))


class _Rounds:
    """A stage 1 whose round r holds one candidate, valid from round ``first_valid`` on."""

    def __init__(self, cands, first_valid):
        self.cands, self.first_valid, self.asked = cands, first_valid, []

    def propose(self, observation):
        return self.propose_round(observation, 0)

    def propose_round(self, observation, r):
        self.asked.append(r)
        if r >= len(self.cands):
            return []
        c = self.cands[r]
        return [dataclasses.replace(c, valid=r >= self.first_valid, fc_score=0.9 if r >= self.first_valid else 0.1)]


def test_propose_ranked_stops_at_the_first_round_with_a_valid_ibs(proposed):
    from cadgrasp.ibs.ranking import FCConfig
    from cadgrasp.pipeline import propose_ranked

    base = [
        dataclasses.replace(c, kept_other=np.zeros(0, np.int64), kept_thumb=np.zeros(0, np.int64)) for c in proposed[0]
    ]
    s = _Rounds(base, first_valid=2)
    out, t, n = propose_ranked(s, None, 5, FCConfig())
    assert s.asked == [0, 1, 2] and n == 3 and len(out) == 3 and [c.valid for c in out] == [False, False, True]
    assert t["stage1"] >= 0 and t["ibs_ranking"] >= 0
    s = _Rounds(base, first_valid=2)
    out, _, n = propose_ranked(s, None, 2, FCConfig())  # the rounds run out first: no valid IBS
    assert s.asked == [0, 1] and n == 2 and not any(c.valid for c in out)
    s = _Rounds(base[:1], first_valid=9)
    out, _, n = propose_ranked(s, None, 4, FCConfig())  # stage 1 runs out of wrist poses
    assert s.asked == [0, 1] and n == 1 and len(out) == 1
    with pytest.raises(ConfigError, match="ibs_rounds"):
        PipelineConfig(ibs_rounds=0)


@pytest.mark.slow
def test_the_pipeline_asks_for_more_rounds_only_while_none_is_valid(stage1, obs):
    fast = LearnedStage1(stage1.scene_net, stage1.wrist, stage1.ibs, dataclasses.replace(SMALL, wrist_top_k=1))
    # an impossible force-closure filter: no candidate of any round passes, so every round is asked for
    from cadgrasp.ibs.ranking import FCConfig

    never = FCConfig(min_kept=10**9)
    cfg = PipelineConfig(optimizer=OptimizerConfig(iterations=2, particles=1), force_closure=never, ibs_rounds=3)
    res = GraspPipeline("leap", fast, cfg).run(obs)
    assert [c.wrist_index for c in res.candidates] == [0, 1, 2] and len(res) == 0 and len(res.skipped) == 3
    res1 = GraspPipeline("leap", fast, dataclasses.replace(cfg, ibs_rounds=1)).run(obs)
    assert [c.wrist_index for c in res1.candidates] == [0]
    # a pipeline that optimizes invalid candidates too proposes one round
    every = GraspPipeline("leap", fast, dataclasses.replace(cfg, skip_invalid=False)).run(obs)
    assert [c.wrist_index for c in every.candidates] == [0] and len(every) == 1
