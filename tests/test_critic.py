"""The grasp critic: its features, its metrics, its data job, its training task and its use in the pipeline."""

import json
import shutil

import numpy as np
import pytest
import torch

from cadgrasp.bench.critic_bench import choose
from cadgrasp.bench.model_metrics import calibration, roc_auc
from cadgrasp.critic.features import CriticFeatures, FeatureConfig, crop_cloud
from cadgrasp.critic.model import CriticConfig, GraspCritic
from cadgrasp.errors import ConfigError, InputError
from cadgrasp.kinematics.hand_model import rotate_link_vectors, transform_link_points

SMALL = FeatureConfig(hand_points=48, cloud_points=64)


@pytest.fixture(scope="module")
def fx():
    return CriticFeatures("leap", SMALL)


def _hand_surface(fx, T, q):
    links = fx.model.forward_kinematics(torch.as_tensor(q[None], dtype=torch.float32),
                                        torch.as_tensor(T[None], dtype=torch.float32))  # fmt: skip
    p = transform_link_points(links, fx.points, fx.link)[0].numpy()
    n = rotate_link_vectors(links, fx.normals, fx.link)[0].numpy()
    return p, n


def _rigid(seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 3))
    Q, R = np.linalg.qr(A)
    Q *= np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] *= -1
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Q, rng.normal(scale=0.2, size=3)
    return T


def test_features_are_the_same_for_a_grasp_and_its_cloud_moved_together(fx, box_grasps):
    g = box_grasps["leap"]
    T, q = g.T_table_wrist[0], g.q[0]
    p, n = _hand_surface(fx, T, q)
    rng = np.random.default_rng(0)
    cloud = p[rng.integers(0, len(p), 300)] + rng.normal(scale=0.01, size=(300, 3))
    cam = np.array([0.5, 0.2, 0.6])
    a = fx(T[None], q[None], [cloud], cam)
    M = _rigid(1)
    moved = cloud @ M[:3, :3].T + M[:3, 3]
    b = fx((M @ T)[None], q[None], [moved], M[:3, :3] @ cam + M[:3, 3])
    for k in a:
        torch.testing.assert_close(a[k].float(), b[k].float(), atol=2e-4, rtol=0)


def test_features_tell_a_cloud_inside_the_hand_from_one_outside_it(fx, box_grasps):
    g = box_grasps["leap"]
    T, q = g.T_table_wrist[0], g.q[0]
    p, n = _hand_surface(fx, T, q)
    inside = fx(T[None], q[None], [p - 0.005 * n])["hand"][0]
    outside = fx(T[None], q[None], [p + 0.005 * n])["hand"][0]
    far = fx(T[None], q[None], [p + 0.5])["hand"][0]
    # channel 7: the nearest cloud point's offset along the hand normal, / depth_m (2 cm)
    assert (inside[:, 7] < -0.2).float().mean() > 0.8 and (outside[:, 7] > 0.2).float().mean() > 0.8
    assert torch.all(far[:, 6] == 1) and torch.all(far[:, 7] == 0)  # nothing within reach: no offset
    assert fx(T[None], q[None], [p + 0.5])["cloud_mask"].sum() == 0


def test_features_see_the_hand_hidden_behind_the_observed_surface(fx, box_grasps):
    g = box_grasps["leap"]
    T, q = g.T_table_wrist[0], g.q[0]
    p, _ = _hand_surface(fx, T, q)
    cam = p.mean(0) + np.array([0.3, -0.2, 0.5])
    u = (cam - p) / np.linalg.norm(cam - p, axis=1, keepdims=True)
    hidden = fx(T[None], q[None], [p + 0.01 * u], cam)["hand"][0]  # a surface 1 cm in front of every hand point
    exposed = fx(T[None], q[None], [p - 0.01 * u], cam)["hand"][0]  # ... 1 cm behind it
    assert torch.all(hidden[:, 9] == 1) and torch.all(exposed[:, 9] == 1)
    torch.testing.assert_close(hidden[:, 8], torch.full_like(hidden[:, 8], 0.5), atol=1e-3, rtol=0)
    torch.testing.assert_close(exposed[:, 8], torch.full_like(exposed[:, 8], -0.5), atol=1e-3, rtol=0)
    blind = fx(T[None], q[None], [p + 0.01 * u])["hand"][0]  # no camera: nothing to say
    assert torch.all(blind[:, 8:] == 0)


def test_crop_keeps_what_is_near_and_at_most_crop_points():
    cfg = FeatureConfig(crop_points=100, crop_radius_m=0.1)
    pts = np.random.default_rng(0).uniform(-0.3, 0.3, size=(20000, 3))
    c = crop_cloud(pts, np.zeros(3), cfg, seed=3)
    assert len(c) == 100 and np.all(np.linalg.norm(c, axis=1) < 0.1)
    np.testing.assert_array_equal(c, crop_cloud(pts, np.zeros(3), cfg, seed=3))


def test_roc_auc_is_the_share_of_ordered_pairs():
    rng = np.random.default_rng(0)
    s = rng.integers(0, 5, 60).astype(float)  # ties on purpose
    y = rng.random(60) < 0.4
    pos, neg = s[y], s[~y]
    pairs = (pos[:, None] > neg[None]).mean() + 0.5 * (pos[:, None] == neg[None]).mean()
    assert roc_auc(s, y) == pytest.approx(pairs)
    assert roc_auc(s, np.ones(60, bool)) is None


def test_calibration_of_a_calibrated_and_of_an_overconfident_predictor():
    rng = np.random.default_rng(0)
    p = rng.random(20000)
    y = rng.random(20000) < p
    assert calibration(p, y)["ece"] < 0.02
    assert calibration(np.where(p > 0.5, 1.0, 0.0), rng.random(20000) < 0.5)["ece"] > 0.4


def test_choose_takes_each_groups_best_first_on_ties():
    g = np.array([0, 0, 0, 1, 1, 2])
    np.testing.assert_array_equal(choose(g, np.array([0.1, 0.5, 0.5, 0.2, 0.1, 0.0])), [1, 3, 5])


def test_critic_saves_and_loads(tmp_path, fx, box_grasps):
    torch.manual_seed(0)
    net = GraspCritic(CriticConfig(width=16, embed=4, features=SMALL)).eval()
    g = box_grasps["leap"]
    x = fx(g.T_table_wrist, g.q, [np.zeros((0, 3))] * len(g))
    net.save_pretrained(tmp_path / "c")
    from cadgrasp.models.pretrained import PretrainedModel

    back = PretrainedModel.from_pretrained(tmp_path / "c")
    assert isinstance(back, GraspCritic)
    torch.testing.assert_close(net.probability(x), back.probability(x))
    with pytest.raises(ConfigError, match="stage2_terms"):
        CriticConfig(stage2_terms=("nonsense",))
    # a critic of the global features and stage 2's terms alone has no point encoders, and needs the terms
    lean = GraspCritic(CriticConfig(points=False, stage2_terms=("penetration", "shortfall"))).eval()
    assert not any(n.startswith(("hand_enc", "cloud_enc", "slot")) for n in lean.state_dict())
    assert lean.probability(x, torch.ones(len(g), 2)).shape == (len(g),)
    with pytest.raises(ValueError, match="pass terms"):
        lean.probability(x)


def test_a_critic_of_one_hand_refuses_another(tmp_path):
    from cadgrasp.critic.scoring import Critic

    GraspCritic(CriticConfig(width=16, embed=4, features=SMALL)).save_pretrained(tmp_path / "c")
    with pytest.raises(InputError, match="judges leap grasps, not allegro"):
        Critic(tmp_path / "c", "allegro")


def test_pipeline_config_checks_the_critic_fields():
    from cadgrasp.pipeline import PipelineConfig

    with pytest.raises(ConfigError, match="critic"):
        PipelineConfig(critic="none")
    with pytest.raises(ConfigError, match="critic_retry_below"):
        PipelineConfig(critic_retry_below=1.5)


@pytest.fixture(scope="module")
def attempts_root(tmp_path_factory, turned_box_grasps):
    """The bundled box with 4 stored grasps, its attempts (2 IBS, observed source) and a hold-out file."""
    from cadgrasp.data.attempts import AttemptsConfig, make_attempts
    from cadgrasp.data.layout import DatasetLayout
    from cadgrasp.examples import BOX_SCENE
    from cadgrasp.formats import save_grasps
    from cadgrasp.stage1 import OracleViewConfig

    r = tmp_path_factory.mktemp("attempts")
    shutil.copy(BOX_SCENE, r / "box_scene.json")
    shutil.copy(BOX_SCENE, r / "box_other.json")
    for name in ("box_scene", "box_other"):
        save_grasps(turned_box_grasps, DatasetLayout(r).grasps(name))
    cfg = AttemptsConfig(grasps_per_scene=2, sources=("observed",), view=OracleViewConfig(width=320, height=240))
    summary = make_attempts(r, cfg)
    (r / "splits").mkdir()
    (r / "splits" / "hold.json").write_text(json.dumps({"val": ["box_other"]}))
    return r, cfg, summary


@pytest.mark.slow
def test_attempts_are_simulated_particles_and_resume(attempts_root):
    from cadgrasp.data.attempts import make_attempts
    from cadgrasp.data.info import attempts_summary
    from cadgrasp.data.layout import DatasetLayout
    from cadgrasp.formats.attempts import load_attempts

    r, cfg, summary = attempts_root
    assert summary["scenes"] == 2 and summary["ibs"] == 4 and summary["attempts"] == 20
    a, meta = load_attempts(DatasetLayout(r).attempts("box_scene"))
    assert meta["hand"] == "leap" and set(a["source"]) == {"observed"}
    assert a["T_table_wrist"].shape == (10, 4, 4) and a["q"].shape == (10, 16)
    assert a["cloud_table"].shape == (2, cfg.cloud_points, 3) and np.all(a["cloud_count"] > 100)
    # the stored cloud is the view's points near each grasp point
    near = a["cloud_table"][0][: a["cloud_count"][0]]
    assert np.all(np.linalg.norm(near - a["T_table_ibs"][0, :3, 3], axis=1) < cfg.cloud_radius_m)
    assert np.all(a["strict"] <= a["protocol"] | (a["reason_strict"] != ""))  # verdicts, reasons where failed
    assert np.all((a["reason_strict"] == "") == a["strict"])
    again = make_attempts(r, cfg)
    assert again["scenes_done"] == 0 and again["scenes_skipped"] == 2
    s = attempts_summary(DatasetLayout(r))
    assert s["sources"]["observed"]["attempts"] == 20 and s["sources"]["observed"]["ibs"] == 4


@pytest.mark.slow
def test_train_and_bench_the_critic_on_attempts(attempts_root, tmp_path):
    from cadgrasp.bench.critic_bench import CriticBenchConfig, bench_critic
    from cadgrasp.training import get_task, train
    from cadgrasp.training.critic_task import AttemptDataset, CriticDataConfig

    r, _, _ = attempts_root
    held = AttemptDataset(r, "leap", SMALL, CriticDataConfig(holdout="splits/hold.json"))
    assert held.scenes == ["box_scene"] and len(held) == 2 and held[0]["target"].shape == (5, 4)
    train(get_task("critic"), r, "ci", tmp_path / "run", overrides={"data.holdout": "splits/hold.json"})
    rep = bench_critic(
        r, CriticBenchConfig(model=str(tmp_path / "run"), split="splits/hold.json", sources=("observed",))
    )
    sel = rep["sources"]["observed"]["selection"]
    assert rep["config"]["scenes"] == 1 and sel["ibs"] == 2
    assert sel["best_of_k"]["strict"] >= max(sel["energy"]["strict"], sel["critic"]["strict"])
    with pytest.raises(Exception, match="no such hold-out file"):
        AttemptDataset(r, "leap", SMALL, CriticDataConfig(holdout="splits/missing.json"))


@pytest.mark.slow
def test_the_pipeline_keeps_the_particle_the_critic_likes_best(tmp_path, box_scene, box_grasps):
    from cadgrasp.critic.scoring import Critic
    from cadgrasp.pipeline import GraspPipeline, PipelineConfig
    from cadgrasp.stage1 import OracleStage1, OracleViewConfig, oracle_view
    from cadgrasp.stage2 import OptimizerConfig

    torch.manual_seed(1)
    GraspCritic(CriticConfig(width=16, embed=4, features=SMALL)).save_pretrained(tmp_path / "c")
    view = oracle_view(box_scene, ["box"], OracleViewConfig(width=320, height=240))
    cands = OracleStage1(box_scene, box_grasps["leap"], "observed").candidates("observed", view.observation)
    cfg = PipelineConfig(optimizer=OptimizerConfig(iterations=20), critic=str(tmp_path / "c"), skip_invalid=False)
    out = GraspPipeline("leap", None, cfg).optimize(cands, observation=view.observation)
    base = out.without_critic
    assert out.success_probability is not None and base is not None and len(out) == len(base) == len(cands)
    critic = Critic(tmp_path / "c", "leap")
    cloud = critic.local_cloud(view.observation.points_table, cands[0].ibs.T_table_ibs[:3, 3])
    cam = view.observation.camera_centre_table
    mine = critic.probability(out.grasps.subset([0]), [cloud], cam)
    np.testing.assert_allclose(mine, out.success_probability[:1], atol=1e-5)
    assert out.success_probability[0] >= base.success_probability[0] - 1e-6  # the best of the particles
    # a complete-scene candidate has no camera to read: the critic needs the observation
    full = OracleStage1(box_scene, box_grasps["leap"], "complete").candidates("complete")
    with pytest.raises(InputError, match="pass the observation"):
        GraspPipeline("leap", None, cfg).optimize(full)


@pytest.mark.slow
def test_attempts_of_the_learned_stage_1(tmp_path, turned_box_grasps):
    from cadgrasp.data.attempts import AttemptsConfig, make_attempts
    from cadgrasp.data.layout import DatasetLayout
    from cadgrasp.examples import BOX_SCENE
    from cadgrasp.formats import save_grasps
    from cadgrasp.formats.attempts import load_attempts
    from cadgrasp.stage1 import OracleViewConfig

    shutil.copy(BOX_SCENE, tmp_path / "box_scene.json")
    save_grasps(turned_box_grasps, DatasetLayout(tmp_path).grasps("box_scene"))
    cfg = AttemptsConfig(
        grasps_per_scene=1, sources=("observed", "learned"), view=OracleViewConfig(width=320, height=240)
    )
    make_attempts(tmp_path, cfg)
    a, _ = load_attempts(DatasetLayout(tmp_path).attempts("box_scene"))
    learned = a["source"] == "learned"
    assert learned.any() and (~learned).sum() == 5
    # every attempt's stored cloud and IBS frame are its own candidate's: the learned ones come after the labels'
    assert len(a["T_table_ibs"]) == len(a["cloud_count"]) == 1 + len(np.unique(a["ibs"][learned]))
    assert a["ibs"][learned].min() == 1


def test_merged_rounds_keep_their_candidates_and_order_by_the_critic():
    from cadgrasp.pipeline import merge_ranked
    from cadgrasp.structures import GraspSet, IBSCandidate, RankedGrasps, SparseIBS

    z = np.zeros(0, np.int64)
    cand = IBSCandidate(SparseIBS(np.arange(5), z, z, np.eye(4)), np.zeros((0, 3)))

    def ranked(n: int, prob: list[float], energy: list[float]) -> RankedGrasps:
        g = GraspSet("leap", tuple(f"j{i}" for i in range(16)), np.tile(np.eye(4), (n, 1, 1)), np.zeros((n, 16)),
                     score=-np.asarray(energy), target=[None] * n, point=np.zeros((n, 3)))  # fmt: skip
        return RankedGrasps(g, np.asarray(energy), np.arange(n), {"contact": np.asarray(energy)},
                            {"optimization": 1.0}, np.zeros(0, np.int64), [cand] * n, np.asarray(prob))  # fmt: skip

    a, b = ranked(2, [0.3, 0.2], [1.0, 2.0]), ranked(2, [0.9, 0.1], [5.0, 0.5])
    m = merge_ranked(a, b, by_critic=True)
    np.testing.assert_array_equal(m.candidate_index, [2, 0, 1, 3])  # b's candidates after a's, best first
    np.testing.assert_allclose(m.success_probability, [0.9, 0.3, 0.2, 0.1])
    assert m.timings["optimization"] == 2.0 and len(m.candidates) == 4
    by_energy = merge_ranked(a, b, by_critic=False)
    np.testing.assert_array_equal(by_energy.candidate_index, [3, 0, 1, 2])


def test_attempt_files_refuse_broken_and_foreign_content(tmp_path):
    from cadgrasp.errors import FormatError
    from cadgrasp.formats.attempts import load_attempts, save_attempts

    n = 5
    cols = {
        "source": np.array(["observed"] * n), "ibs": np.zeros(n, np.int64), "particle": np.arange(n),
        "T_table_wrist": np.tile(np.eye(4), (n, 1, 1)), "q": np.zeros((n, 16)), "protocol": np.ones(n, bool),
        "strict": np.zeros(n, bool), "reason_protocol": np.array([""] * n), "reason_strict": np.array(["dropped"] * n),
        "grasp_penetration_m": np.zeros(n), "self_penetration_m": np.zeros(n), "energy": np.ones(n),
        "cloud_table": np.zeros((1, 16, 3), np.float32), "cloud_count": np.array([16]),
        "T_table_ibs": np.eye(4)[None], "camera_table": np.ones(3),
    }  # fmt: skip
    save_attempts(tmp_path / "a.npz", cols, {"scene": "s", "hand": "leap"})
    back, meta = load_attempts(tmp_path / "a.npz")
    assert meta == {"scene": "s", "hand": "leap"} and np.array_equal(back["particle"], cols["particle"])
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(FormatError, match="bad.npz"):
        load_attempts(tmp_path / "bad.npz")
    np.savez(tmp_path / "views.npz", format=np.array("cadgrasp.view"), version=np.array(1))
    with pytest.raises(FormatError, match="cadgrasp.attempts"):
        load_attempts(tmp_path / "views.npz")
    with pytest.raises(FormatError, match="IBS without a stored cloud"):
        save_attempts(tmp_path / "c.npz", {**cols, "ibs": np.full(n, 3)}, {})
        load_attempts(tmp_path / "c.npz")


def test_the_shipped_critic_loads_with_its_card_and_scores_a_grasp(box_grasps):
    from cadgrasp.critic.scoring import Critic
    from cadgrasp.models.pretrained import default_weights_dir, read_model_config

    folder = default_weights_dir("grasp_critic")
    meta = read_model_config(folder)
    assert meta["sha256"] in (folder / "MODEL_CARD.md").read_text()
    critic = Critic("default", "leap")
    g = box_grasps["leap"]
    names = critic.model.config.stage2_terms
    p = critic.probability(g, [np.zeros((0, 3))] * len(g), None, {n: np.zeros(len(g)) for n in names})
    assert p.shape == (len(g),) and np.all((p > 0) & (p < 1))
    with pytest.raises(InputError, match="terms"):
        critic.probability(g, [np.zeros((0, 3))] * len(g))


def test_the_critics_bars_are_issue_40s_numbers():
    from cadgrasp.bench.main.bench import CRITIC_GOAL_S_PER_GRASP, runtime_table
    from cadgrasp.bench.oracle import critic_bars

    ok = critic_bars(
        {"success_protocol": 0.96, "success_strict": 0.95}, {"success_protocol": 0.9, "success_strict": 0.86}
    )
    assert ok["met"] and ok["strict_gain_points"]["value"] == pytest.approx(9.0)
    short = critic_bars(
        {"success_protocol": 0.843, "success_strict": 0.638}, {"success_protocol": 0.882, "success_strict": 0.636}
    )
    assert not short["met"] and not short["success_strict"]["met"] and not short["strict_gain_points"]["met"]
    assert (short["success_protocol"]["bar"], short["success_strict"]["bar"]) == (0.96, 0.94)
    rec = {"row": "cadgrasp", "grasp": 1, "timings": {"critic": 0.15, "total": 2.0}}
    rt = runtime_table([rec], ["cadgrasp"])["cadgrasp"]
    assert CRITIC_GOAL_S_PER_GRASP == 0.1 and rt["critic_goal_met"] is False
