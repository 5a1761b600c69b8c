import dataclasses

import numpy as np
import pytest
import torch

from cadgrasp.errors import CadGraspError, ConfigError, InputError
from cadgrasp.geometry import invert_transform
from cadgrasp.geometry.rot6d import matrix_to_rot6d, rot6d_to_matrix
from cadgrasp.ibs import IBSLabeler, ibs_point_sets
from cadgrasp.kinematics import HandModel, sample_hand_point_sets, transform_link_points
from cadgrasp.kinematics.energies import joint_limit_energy, self_penetration_energy
from cadgrasp.pipeline import GraspPipeline, PipelineConfig
from cadgrasp.sim_eval import EvalConfig, evaluate_grasps, legacy_rules
from cadgrasp.stage1 import OracleStage1
from cadgrasp.stage2 import (
    EnergyWeights,
    IBSGraspOptimizer,
    InputConfig,
    OptimizerConfig,
    SettleConfig,
    contact_energy,
    ibs_penetration_energy,
    optimizer_before,
    prepare_inputs,
)
from cadgrasp.stage2.energies import rotation_prior_energy
from cadgrasp.stage2.recovery import determined_inputs, recovery_errors
from cadgrasp.structures import IBSCandidate, SparseIBS
from conftest import HANDS

D = torch.float64


def test_rot6d_roundtrip_and_orthonormal():
    R = torch.linalg.qr(torch.randn(8, 3, 3, dtype=D))[0]
    R = R * torch.sign(torch.det(R))[:, None, None]
    torch.testing.assert_close(rot6d_to_matrix(matrix_to_rot6d(R)), R)
    M = rot6d_to_matrix(torch.randn(8, 6, dtype=D))
    torch.testing.assert_close(M.transpose(1, 2) @ M, torch.eye(3, dtype=D).expand(8, 3, 3))
    assert torch.allclose(torch.det(M), torch.ones(8, dtype=D))


def test_joint_limit_energy_zero_inside_and_gradient():
    lo, hi = torch.zeros(3, dtype=D), torch.ones(3, dtype=D)
    assert joint_limit_energy(torch.tensor([[0.2, 0.5, 0.9]], dtype=D), lo, hi).item() == 0.0
    q = torch.tensor([[-0.3, 0.5, 1.4]], dtype=D, requires_grad=True)
    assert joint_limit_energy(q, lo, hi).item() == pytest.approx(0.7)
    assert torch.autograd.gradcheck(lambda x: joint_limit_energy(x, lo, hi), (q,))


def test_self_penetration_energy():
    k = torch.tensor([[[0.0, 0, 0], [0.03, 0, 0], [0.1, 0, 0]]], dtype=D, requires_grad=True)
    r = torch.tensor([0.02, 0.02, 0.02], dtype=D)
    mask = torch.ones(3, 3, dtype=torch.bool)
    assert self_penetration_energy(k, r, mask).item() == pytest.approx(0.01)  # one pair overlaps by 1 cm
    mask[0, 1] = mask[1, 0] = False  # adjacent links: not counted
    assert self_penetration_energy(k, r, mask).item() == 0.0
    mask[:] = True
    assert torch.autograd.gradcheck(lambda x: self_penetration_energy(x, r, mask), (k,))


def test_ibs_penetration_energy_positive_only_on_the_object_side():
    ibs = torch.tensor(
        [[[x, y, 0.0] for x in np.linspace(-0.05, 0.05, 11) for y in np.linspace(-0.05, 0.05, 11)]], dtype=D
    )
    n = torch.zeros_like(ibs)
    n[..., 2] = 1.0  # hand side is +z
    above = torch.tensor([[[0.01, 0.0, 0.02], [0.0, 0.02, 0.005]]], dtype=D)
    assert ibs_penetration_energy(above, ibs, n).item() == 0.0
    below = torch.tensor([[[0.01, 0.0, -0.004], [0.0, 0.02, 0.005]]], dtype=D, requires_grad=True)
    assert ibs_penetration_energy(below, ibs, n).item() == pytest.approx(0.002)  # mean of (0.004, 0)
    assert torch.autograd.gradcheck(lambda x: ibs_penetration_energy(x, ibs, n), (below,))


def test_contact_energy_zero_when_points_coincide_and_gradient():
    c = torch.tensor([[[0.0, 0, 0], [0.01, 0, 0]]], dtype=D)
    t = torch.tensor([[[0.0, 0.05, 0]]], dtype=D)
    assert contact_energy(c.clone(), c, t.clone(), t).item() == pytest.approx(0.0, abs=1e-12)
    fingers = (c + torch.tensor([0.0, 0.0, 0.003], dtype=D)).requires_grad_(True)
    thumb = (t + torch.tensor([0.0, 0.0, 0.002], dtype=D)).requires_grad_(True)
    e = contact_energy(fingers, c, thumb, t)
    assert e.item() == pytest.approx(80 * 0.003 + 2 * 0.003 + 100 * 0.002)  # unsquared distances
    assert torch.autograd.gradcheck(lambda f, h: contact_energy(f, c, h, t), (fingers, thumb))


def test_rotation_prior_is_one_minus_cos_of_the_angle_and_gradient():
    from scipy.spatial.transform import Rotation

    R = Rotation.random(16, random_state=0)
    r6 = matrix_to_rot6d(torch.tensor(R.as_matrix(), dtype=D)).requires_grad_(True)
    e = rotation_prior_energy(r6)
    assert np.allclose(e.detach().numpy(), 1.0 - np.cos(R.magnitude()), atol=1e-12)  # scipy: the angle
    assert rotation_prior_energy(matrix_to_rot6d(torch.eye(3, dtype=D)[None])).item() == pytest.approx(0.0, abs=1e-15)
    assert torch.autograd.gradcheck(rotation_prior_energy, (r6,))


@pytest.mark.slow
def test_rotation_prior_keeps_the_palm_nearer_the_ibs_frame(box_case):
    """Weight 0 adds no term (the official energies); with the prior (LEAP's default 30) the chosen palm turns less
    from the IBS frame."""
    inp = prepare_inputs([box_case], InputConfig(seed=1))
    angle = {}
    for w in (0.0, 30.0):
        opt = IBSGraspOptimizer("leap", OptimizerConfig(iterations=40, weights=EnergyWeights(rotation=w)))
        res = opt.optimize(inp)
        assert ("rotation" in res.terms) == (w > 0)
        T_ibs_wrist = np.linalg.inv(inp.T_table_ibs[0]) @ res.grasps.T_table_wrist[0]
        T_ibs_palm = T_ibs_wrist @ np.linalg.inv(opt.T_palm_root.cpu().double().numpy())
        angle[w] = np.arccos(np.clip((np.trace(T_ibs_palm[:3, :3]) - 1) / 2, -1, 1))
    assert angle[30.0] < angle[0.0]


def test_rotation_prior_default_is_per_hand():
    """rotation = None (the default) is 30 for LEAP, whose wrist the IBS frames carry, and 0 (no term) for another
    hand; a number given is kept for any hand."""
    from cadgrasp.stage2 import ROTATION_PRIOR_WEIGHTS

    assert EnergyWeights().rotation is None and ROTATION_PRIOR_WEIGHTS == {"leap": 30.0}
    assert EnergyWeights().for_hand("leap") == EnergyWeights(rotation=30.0)
    assert EnergyWeights().for_hand("allegro") == EnergyWeights(rotation=0.0)
    assert EnergyWeights(rotation=10.0).for_hand("allegro").rotation == 10.0
    assert IBSGraspOptimizer("allegro", OptimizerConfig()).cfg.weights.rotation == 0.0
    assert IBSGraspOptimizer("leap", OptimizerConfig()).cfg.weights.rotation == 30.0


def test_weights_are_validated():
    with pytest.raises(ConfigError, match="penetration"):
        EnergyWeights(penetration=-1.0)
    with pytest.raises(ConfigError, match="particles"):
        OptimizerConfig(particles=0)
    with pytest.raises(ConfigError, match="threads"):
        OptimizerConfig(threads=0)
    with pytest.raises(ConfigError, match="n_thumb"):
        InputConfig(n_thumb=0)


@pytest.mark.parametrize("hand", ["leap", "allegro"])
def test_level_fk_and_point_carrier_match_hand_model(hand):
    from cadgrasp.stage2.fast_fk import LevelFK, PointCarrier

    m = HandModel(hand, dtype=D)
    gen = torch.Generator().manual_seed(0)
    q = m.q_lower + (m.q_upper - m.q_lower) * torch.rand(6, m.spec.num_joints, generator=gen, dtype=D)
    R = torch.linalg.qr(torch.randn(6, 3, 3, generator=gen, dtype=D))[0]
    T = torch.eye(4, dtype=D).repeat(6, 1, 1)
    T[:, :3, :3] = R * torch.det(R)[:, None, None]
    T[:, :3, 3] = torch.randn(6, 3, generator=gen, dtype=D)
    poses = LevelFK(m)(q, T)
    torch.testing.assert_close(poses, m.forward_kinematics(q, T))
    ps = sample_hand_point_sets(m)
    a, b = PointCarrier([(ps.keypoints, ps.keypoint_link), (ps.surface_points, ps.surface_link)])(poses)
    torch.testing.assert_close(a, transform_link_points(poses, ps.keypoints, ps.keypoint_link))
    torch.testing.assert_close(b, transform_link_points(poses, ps.surface_points, ps.surface_link))
    # the same gradient w.r.t. the link poses (the grouped layout is only a reordering)
    w = torch.randn(b.shape, generator=gen, dtype=D)
    leaf = poses.detach().requires_grad_(True)
    (PointCarrier([(ps.surface_points, ps.surface_link)])(leaf)[0] * w).sum().backward()
    ref = leaf.detach().requires_grad_(True)
    (transform_link_points(ref, ps.surface_points, ps.surface_link) * w).sum().backward()
    torch.testing.assert_close(leaf.grad, ref.grad)


def _reference_points(opt, t, r6, q):
    """The optimizer's hand points by the autograd path: rot6d_to_matrix, LevelFK, PointCarrier."""
    B = t.shape[0]
    T = torch.eye(4, dtype=t.dtype).repeat(B, 1, 1)
    T[:, :3, :3] = rot6d_to_matrix(r6)
    T[:, :3, 3] = t
    return torch.cat(opt._carry(opt._fk(q, T @ opt.T_palm_root)), 1)


def _random_pose(opt, B, gen, dtype):
    t = torch.randn(B, 3, generator=gen, dtype=dtype) * 0.1
    r6 = torch.randn(B, 6, generator=gen, dtype=dtype)
    m = opt.hand
    q = m.q_lower.to(dtype) + (m.q_upper - m.q_lower).to(dtype) * torch.rand(
        B, m.spec.num_joints, generator=gen, dtype=dtype
    )
    return t, r6, q


@pytest.mark.parametrize("hand", ["leap", "allegro"])
def test_fused_hand_points_match_the_autograd_path_in_value_and_gradient(hand):
    # float32, as the optimizer runs: the same points and the same gradient w.r.t. (t, r6, q) for a random
    # weighting of every point, at random poses and joints (all five particles at once)
    opt = IBSGraspOptimizer(hand, OptimizerConfig())
    gen = torch.Generator().manual_seed(3)
    t, r6, q = _random_pose(opt, 5, gen, torch.float32)
    w = torch.randn(5, sum(opt._carry.sizes), 3, generator=gen)
    grads = []
    for f in (lambda *x: _reference_points(opt, *x), opt._points):
        x = [v.clone().requires_grad_(True) for v in (t, r6, q)]
        pts = f(*x)
        (pts * w).sum().backward()
        grads.append((pts.detach(), [v.grad for v in x]))
    torch.testing.assert_close(grads[1][0], grads[0][0], rtol=0, atol=1e-6)
    for got, ref in zip(grads[1][1], grads[0][1]):
        torch.testing.assert_close(got, ref, rtol=1e-4, atol=1e-4 * ref.abs().max().item())


@pytest.mark.slow
def test_fused_hand_points_gradient_matches_finite_differences():
    # float64 gradcheck (central differences) of the hand-written backward through palm pose, tree and points
    from cadgrasp.stage2.fast_fk import LevelFK, PointCarrier
    from cadgrasp.stage2.hand_points import HandPoints

    m = HandModel("leap", dtype=D)
    ps = sample_hand_point_sets(m)
    pick = torch.arange(0, len(ps.surface_points), 37)  # a spread of points on every link
    carrier = PointCarrier([(ps.keypoints, ps.keypoint_link), (ps.surface_points[pick], ps.surface_link[pick])])
    hp = HandPoints(LevelFK(m), carrier, torch.linalg.inv(m.T_root_palm))
    gen = torch.Generator().manual_seed(5)
    t = (torch.randn(2, 3, generator=gen, dtype=D) * 0.1).requires_grad_(True)
    r6 = torch.randn(2, 6, generator=gen, dtype=D).requires_grad_(True)
    q = (m.default_q(2) + 0.3 * torch.randn(2, m.spec.num_joints, generator=gen, dtype=D)).requires_grad_(True)
    assert torch.autograd.gradcheck(hp, (t, r6, q), eps=1e-6, atol=1e-6, rtol=1e-4)


def test_optimizer_with_fused_hand_points_reaches_the_autograd_paths_energies(box_case):
    # the two paths differ only in float rounding: on a ground-truth IBS the same particles end at the same
    # energies to within a small tolerance
    inp = prepare_inputs([box_case])
    cfg = OptimizerConfig(iterations=30)
    fused = IBSGraspOptimizer("leap", cfg).optimize(inp)
    ref_opt = IBSGraspOptimizer("leap", cfg)
    ref_opt.fused_points = False
    ref = ref_opt.optimize(inp)
    np.testing.assert_allclose(fused.all_energy, ref.all_energy, rtol=1e-3, atol=1e-4)


def test_split_nearest_search_is_the_single_search():
    from scipy.spatial import cKDTree

    from cadgrasp.stage2.optimizer import _query

    rng = np.random.default_rng(0)
    tree = cKDTree(rng.normal(size=(500, 3)) * 0.05)
    q = rng.normal(size=(7501, 3)) * 0.1
    for bound in (np.inf, 0.03):
        d0, k0 = tree.query(q, k=1, distance_upper_bound=bound)
        for threads in (1, 2, 3, 16):
            d, k = _query(tree, q, bound, threads)
            np.testing.assert_array_equal(d, d0)
            np.testing.assert_array_equal(k, k0)
    d, k = _query(tree, q[:10], 0.03, 2)  # too few to split
    np.testing.assert_array_equal(k, tree.query(q[:10], k=1, distance_upper_bound=0.03)[1])


def test_search_threads_default_to_torchs_and_do_not_change_results(box_case):
    with pytest.raises(ConfigError, match="search_threads"):
        OptimizerConfig(search_threads=0)
    inp = prepare_inputs([box_case])
    out = []
    for n in (1, 2):
        opt = IBSGraspOptimizer("leap", OptimizerConfig(iterations=8, search_threads=n))
        out.append(opt.optimize(inp).all_energy)
        assert opt._search_threads == n
    np.testing.assert_array_equal(out[0], out[1])
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        opt = IBSGraspOptimizer("leap", OptimizerConfig(iterations=2))
        opt.optimize(inp)
        assert opt._search_threads == 2  # the caller's threads, not the one the small-batch rule then uses
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_numpy_argmin_is_torch_min_indices_with_ties_and_nan():
    from cadgrasp.stage2.energies import _argmin

    gen = torch.Generator().manual_seed(0)
    D = torch.randint(0, 4, (3, 7, 5), generator=gen).float()  # many ties
    D[1, 2, 3] = float("nan")
    for dim in (-1, 1):
        torch.testing.assert_close(_argmin(D, dim), D.min(dim).indices)


def test_kd_tree_nearest_ibs_points_are_the_brute_force_ones():
    # the CPU path's trees (unbalanced, uncompacted) on IBS points drawn with replacement (duplicates, as the
    # inputs), queried from near and far: the same nearest distance as an exhaustive search, per particle's IBS
    opt = IBSGraspOptimizer("leap", OptimizerConfig())
    gen = torch.Generator().manual_seed(4)
    voxels = torch.randint(-20, 20, (2, 300, 3), generator=gen).float() * 0.005
    points = torch.gather(voxels, 1, torch.randint(0, 300, (2, 1024, 1), generator=gen).expand(-1, -1, 3))
    rep = torch.tensor([0, 0, 1, 1, 1])
    hand = torch.randn(5, 1500, 3, generator=gen) * torch.tensor([0.02, 0.05, 0.2])  # up to ~60 cm away
    normals = torch.nn.functional.normalize(torch.randn(2, 300, 3, generator=gen), dim=-1)
    normals = torch.gather(normals, 1, torch.randint(0, 300, (2, 1024, 1), generator=gen).expand(-1, -1, 3))
    for attrs in (None, normals):  # the trees hold each distinct point (or (point, normal) pair) once
        opt._j, opt._trees = {}, {}
        j, near = opt._nearest("ibs", hand, points, points[rep], rep, fresh=True, normals=attrs)
        assert near is None  # an unbounded search
        got = (hand - torch.gather(points[rep], 1, j.unsqueeze(-1).expand(-1, -1, 3))).norm(dim=-1)
        ref = torch.cdist(hand.double(), points[rep].double(), compute_mode="donot_use_mm_for_euclid_dist")
        torch.testing.assert_close(got.double(), ref.min(-1).values, rtol=0, atol=1e-6)
    # a bounded search: the exhaustive answer for the points within the bound, marked; the others unmarked
    opt._j, opt._trees = {}, {}
    j, near = opt._nearest("ibs", hand, points, points[rep], rep, fresh=True, normals=normals, bound_m=0.03)
    d_ref = torch.cdist(hand.double(), points[rep].double(), compute_mode="donot_use_mm_for_euclid_dist").min(-1).values
    torch.testing.assert_close(near, d_ref <= 0.03)
    assert 0 < near.sum() < near.numel()
    got = (hand - torch.gather(points[rep], 1, j.unsqueeze(-1).expand(-1, -1, 3))).norm(dim=-1)
    torch.testing.assert_close(got.double()[near], d_ref[near], rtol=0, atol=1e-6)
    # a step that is not fresh reuses the last answer
    assert opt._nearest("ibs", hand + 1.0, points, points[rep], rep, fresh=False)[0] is j


def test_penetration_counts_only_the_points_marked_near():
    ibs = torch.tensor([[[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]]], dtype=D)
    n = torch.zeros_like(ibs)
    n[..., 2] = 1.0
    hand = torch.tensor([[[0.0, 0.0, -0.004], [0.01, 0.0, -0.05]]], dtype=D)
    assert ibs_penetration_energy(hand, ibs, n).item() == pytest.approx((0.004 + 0.05) / 2)
    near = torch.tensor([[True, False]])
    assert ibs_penetration_energy(hand, ibs, n, near=near).item() == pytest.approx(0.004 / 2)


def test_nearest_radius_is_validated_and_none_searches_everything(box_case):
    for bad in (0.0, -0.01, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="nearest_radius_m"):
            OptimizerConfig(nearest_radius_m=bad)
    inp = prepare_inputs([box_case])
    opt = IBSGraspOptimizer("leap", OptimizerConfig(iterations=4, nearest_radius_m=None))
    calls = []
    orig = opt._nearest
    opt._nearest = lambda *a, **k: calls.append(k.get("bound_m", a[7] if len(a) > 7 else None)) or orig(*a, **k)
    opt.optimize(inp)
    assert calls and all(b is None for b in calls)
    opt = IBSGraspOptimizer("leap", OptimizerConfig(iterations=4, settle=SettleConfig(iterations=2)))
    calls.clear()
    orig = opt._nearest
    opt._nearest = lambda *a, **k: calls.append(a[7] if len(a) > 7 else k.get("bound_m")) or orig(*a, **k)
    opt.optimize(inp)
    assert calls[:-1] == [0.03] * 6 and calls[-1] is None  # both phases and the settling; the final ranking: all


@pytest.fixture(scope="module")
def box_case(box_scene, box_grasps):
    """The bundled LEAP box grasp's ground-truth IBS, ranked against the complete-scene cloud."""
    cands = OracleStage1(box_scene, box_grasps["leap"], "complete").propose(None)
    return GraspPipeline("leap", None, PipelineConfig(optimizer=OptimizerConfig(iterations=1))).rank(cands)[0]


def test_stage2_normals_are_the_all_voxel_normals_at_the_drawn_points(box_case):
    """prepare_inputs computes normals only at the drawn IBS voxels: the same as orienting every voxel's normal
    and then drawing (the official order), point for point; the draw itself is unchanged."""
    from cadgrasp.ibs.encoding import grid_of
    from cadgrasp.ibs.ranking import orient_towards_hand, pca_normals

    cfg = InputConfig(seed=3)
    inp = prepare_inputs([box_case], cfg)
    g = grid_of(box_case.ibs)
    surf = g.centre_of(box_case.ibs.occupancy)
    pick = np.random.default_rng(cfg.seed).integers(len(surf), size=cfg.n_surface)
    every = orient_towards_hand(
        surf, pca_normals(surf, surf, 2.0 * g.voxel_m + 1e-9), box_case.cloud, box_case.ibs.T_table_ibs
    )
    np.testing.assert_array_equal(inp.surface[0].numpy(), surf[pick].astype(np.float32))
    np.testing.assert_array_equal(inp.normals[0].numpy(), every[pick].astype(np.float32))
    assert len(np.unique(pick)) < len(surf)  # the case the shortcut is for


def _pipeline(hand: str, cfg: OptimizerConfig | None = None) -> GraspPipeline:
    return GraspPipeline(hand, None, PipelineConfig(optimizer=cfg or OptimizerConfig()))


def _contact_distances(hand: str, grasps, ibs):
    hm = HandModel(hand, dtype=D)
    ps = sample_hand_point_sets(hm)
    poses = hm.forward_kinematics(torch.tensor(grasps.q), torch.tensor(grasps.T_table_wrist))
    pts = transform_link_points(poses, ps.surface_points, ps.surface_link)[0].numpy()
    sets = ibs_point_sets(ibs, "table")
    return {k: np.linalg.norm(sets[k][:, None] - pts[None], axis=-1).min(1) for k in ("other", "thumb")}


@pytest.mark.slow
def test_leap_recovers_the_grasp_from_its_own_ibs(box_scene, box_grasps, box_case):
    ibs = box_case.ibs
    assert box_case.valid and len(box_case.kept_other) >= 10
    threads = torch.get_num_threads()
    # the official energies (the collision-aware defaults trade contact distance for clearance: the test below)
    pipe = _pipeline("leap", optimizer_before())
    ranked = pipe.optimize([box_case])
    res = pipe.optimizer.optimize(prepare_inputs([box_case]), ["box"])  # the pipeline's stage 2, unwrapped
    assert ranked.energy[0] == res.energy[0] and ranked.candidate_index.tolist() == [0]
    assert torch.get_num_threads() == threads  # the small-batch thread setting is restored
    g, g0 = res.grasps, box_grasps["leap"]
    # it holds (strict by the rule before the grasp-pose checks, which the official energies do not pass)
    for cfg in (EvalConfig(), legacy_rules(EvalConfig(mode="strict"))):
        assert evaluate_grasps(box_scene, g, cfg).records[0].success
    # the IBS contacts are realized by the hand as closely as by the original grasp
    d, d0 = _contact_distances("leap", g, ibs), _contact_distances("leap", g0, ibs)
    for k in ("other", "thumb"):
        assert np.median(d[k]) < 0.006 and np.median(d[k]) < np.median(d0[k]) + 0.002
    # the pose is close to the original, but not within 1 cm: a labelled IBS does not determine the grasp
    # (with the official energies the original has a higher energy, 1.12, than the pose found, 0.87; see
    # docs/optimize.md; measured 2.1 cm, 16.7 deg). Recovery from an IBS that does: the tests below.
    dT = invert_transform(g0.T_table_wrist[0]) @ g.T_table_wrist[0]
    assert np.linalg.norm(dT[:3, 3]) < 0.035
    assert np.degrees(np.arccos(np.clip((np.trace(dT[:3, :3]) - 1) / 2, -1, 1))) < 25
    assert res.terms["penetration"][0] < 1e-3 and res.terms["joint"][0] < 1e-3
    assert np.all(np.isfinite(res.all_energy)) and res.energy[0] == res.all_energy.min()


def test_collision_aware_defaults_pass_the_grasp_pose_checks(box_scene, box_case):
    """From the box's ground-truth IBS (complete cloud, seed 0) the official energies sink the fingertips 4.8 mm into
    the box and cross two fingers by 11.8 mm; the defaults (cover self-penetration, joints-only settling) give a
    grasp that passes today's strict judge. (Seed 1 still sinks the middle fingertip 6.4 mm: docs/optimize.md.)"""
    strict = EvalConfig(mode="strict")
    before = _pipeline("leap", optimizer_before()).optimize([box_case]).grasps
    rec = evaluate_grasps(box_scene, before, strict).records[0]
    assert rec.grasp_penetration_m > 0.002 and rec.self_penetration_m > 0.001 and not rec.success
    res = _pipeline("leap").optimize([box_case])
    rec = evaluate_grasps(box_scene, res.grasps, strict).records[0]
    assert rec.grasp_penetration_m <= 0.002 and rec.self_penetration_m <= 0.001 and rec.success, rec.reason
    assert evaluate_grasps(box_scene, res.grasps, EvalConfig()).records[0].success


def test_settling_moves_only_the_joints_unless_asked(box_case):
    inp = prepare_inputs([box_case])
    main = IBSGraspOptimizer("leap", OptimizerConfig(iterations=20, settle=SettleConfig(iterations=0))).optimize(inp)
    for move, same in ((False, True), (True, False)):
        cfg = OptimizerConfig(iterations=20, settle=SettleConfig(iterations=10, move_wrist=move))
        g = IBSGraspOptimizer("leap", cfg).optimize(inp).grasps
        assert np.allclose(g.T_table_wrist, main.grasps.T_table_wrist, atol=1e-6) == same
        assert not np.allclose(g.q, main.grasps.q, atol=1e-4)


def test_allegro_optimizes_against_the_same_leap_ibs(box_scene, box_case):
    ibs = box_case.ibs
    g = _pipeline("allegro", OptimizerConfig(iterations=60)).optimize([box_case]).grasps
    assert g.hand == "allegro" and g.q.shape == (1, 16) and np.all(np.isfinite(g.T_table_wrist))
    d = _contact_distances("allegro", g, ibs)
    assert np.median(d["thumb"]) < 0.02 and np.median(d["other"]) < 0.02


def test_degenerate_inputs(box_case):
    ibs, cloud = box_case.ibs, box_case.cloud
    no_contacts = SparseIBS(ibs.occupancy, np.zeros(0, np.int64), np.zeros(0, np.int64), ibs.T_table_ibs)
    inp = prepare_inputs([IBSCandidate(no_contacts, cloud, "complete")])  # documented fallback: surface points
    assert inp.other.shape == (1, 80, 3) and inp.thumb.shape == (1, 20, 3)
    res = IBSGraspOptimizer("leap", OptimizerConfig(iterations=4)).optimize(inp)
    assert np.all(np.isfinite(res.energy))
    bad = SparseIBS(ibs.occupancy, ibs.other, ibs.thumb, np.full((4, 4), np.nan))
    with pytest.raises(InputError, match="NaN"):
        prepare_inputs([IBSCandidate(bad, cloud, "complete")])
    with pytest.raises(InputError, match="surface voxels"):
        prepare_inputs([IBSCandidate(SparseIBS(ibs.occupancy[:2], ibs.other, ibs.thumb, ibs.T_table_ibs), cloud)])
    with pytest.raises(InputError, match="no IBS candidate"):
        prepare_inputs([])
    with pytest.raises(InputError, match="cloud_source"):
        IBSCandidate(ibs, cloud, "partial")
    # an invalid candidate is skipped by default (the official pipeline), optimized on request
    invalid = GraspPipeline("leap", None, PipelineConfig(optimizer=OptimizerConfig(iterations=2))).optimize(
        [IBSCandidate(no_contacts, cloud, "complete")]
    )
    assert len(invalid) == 0 and invalid.skipped.tolist() == [0] and invalid.candidates[0].valid is False


def test_batch_of_ibs_and_ablation_switches(box_case):
    inp = prepare_inputs([box_case, box_case], InputConfig(seed=1))
    for cfg in (
        OptimizerConfig(iterations=6, particles=2),
        OptimizerConfig(iterations=6, decomposition=False),
        OptimizerConfig(iterations=6, weights=EnergyWeights(penetration=0.0)),
    ):
        res = IBSGraspOptimizer("leap", cfg).optimize(inp, ["box", "box"])
        assert len(res.grasps) == 2 and res.all_energy.shape == (2, cfg.particles)
        assert ("penetration" in res.terms) == (cfg.weights.penetration > 0)


def _with_point(scene, grasps):
    return dataclasses.replace(grasps, point=IBSLabeler(scene, grasps.hand).grasp_points(grasps)[0])


def test_recovery_errors_of_known_offsets(box_grasps):
    g0 = box_grasps["leap"]
    e = recovery_errors(g0, g0)
    assert e.wrist_m[0] < 1e-9 and e.wrist_deg[0] < 1e-4 and e.fingertip_m.max() < 1e-9
    moved = dataclasses.replace(g0, T_table_wrist=g0.T_table_wrist.copy())
    moved.T_table_wrist[0, :3, 3] += [0.03, 0.04, 0.0]  # a rigid shift moves every fingertip with the wrist
    e = recovery_errors(g0, moved)
    assert e.wrist_m[0] == pytest.approx(0.05) and np.allclose(e.fingertip_m, 0.05)
    a = np.radians(10.0)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    turned = dataclasses.replace(g0, T_table_wrist=g0.T_table_wrist.copy())
    turned.T_table_wrist[0, :3, :3] = g0.T_table_wrist[0, :3, :3] @ Rz  # about the wrist origin
    e = recovery_errors(g0, turned)
    assert e.wrist_m[0] < 1e-9 and e.wrist_deg[0] == pytest.approx(10.0)
    with pytest.raises(CadGraspError, match="same hand"):
        recovery_errors(g0, box_grasps["allegro"])


@pytest.mark.slow
def test_determined_inputs_have_their_minimum_at_the_grasp(box_scene, box_grasps):
    g0 = _with_point(box_scene, box_grasps["leap"])
    opt = IBSGraspOptimizer("leap")
    inp = determined_inputs(opt, g0, offset_m=0.003)
    T_ibs_wrist = torch.tensor(invert_transform(inp.T_table_ibs[0]) @ g0.T_table_wrist[0], dtype=torch.float32)
    poses = opt.hand.forward_kinematics(torch.tensor(g0.q, dtype=torch.float32), T_ibs_wrist[None])
    fingers = transform_link_points(poses, opt.finger_pts, opt.finger_link)
    thumb = transform_link_points(poses, opt.thumb_pts, opt.thumb_link)
    # the forward contact terms vanish at the grasp (the contacts are its own palmar points) ...
    assert float(contact_energy(fingers, inp.other, thumb, inp.thumb, 80.0, 0.0, 100.0)) < 1e-6
    # ... and grow when the hand moves
    assert float(contact_energy(fingers + 0.02, inp.other, thumb + 0.02, inp.thumb, 80.0, 0.0, 100.0)) > 1.0
    # the surface hugs the hand at >= 0.9 offset: the hand at the grasp is on its inner side, a moved one not
    surf = transform_link_points(poses, opt.surf_pts, opt.surf_link)
    assert float(torch.cdist(inp.surface, surf).min()) > 0.9 * 0.003 - 1e-4

    def pen(pts):
        return float(
            ibs_penetration_energy(pts, inp.surface, inp.normals, torch.cdist(pts, inp.surface).min(-1).indices)
        )

    assert pen(surf) < 3e-4 and pen(surf + torch.tensor([0.0, 0.0, 0.01])) > 5 * pen(surf)
    with pytest.raises(CadGraspError, match="point"):
        determined_inputs(opt, box_grasps["leap"])
    with pytest.raises(CadGraspError, match="hand"):
        determined_inputs(opt, _with_point(box_scene, box_grasps["allegro"]))


@pytest.mark.slow
@pytest.mark.parametrize("hand", HANDS)
def test_recovers_a_known_grasp_from_an_ibs_that_determines_it(box_scene, box_grasps, hand):
    """The issue's bar (wrist within 1 cm, fingertip contacts within 5 mm) for the optimizer itself."""
    g0 = _with_point(box_scene, box_grasps[hand])
    if hand == "leap":
        # the bundled grasp's index and middle pads sit 1 mm apart (it was designed not to cross them): seeds 1-3
        # recover it with wrist <= 0.5 mm / 0.5 deg and fingertips <= 1.7 mm, and pass strict mode under the
        # grasp-pose checks; seed 0 leaves the index 8.8 mm off, caught against the middle finger (self-collision
        # 3.1 mm). The bar holds on 3 of 4 seeds, every one recovers the wrist.
        met = 0
        for seed in range(4):
            opt = IBSGraspOptimizer(hand, OptimizerConfig(seed=seed))
            res = opt.optimize(determined_inputs(opt, g0), ["box"])
            e = recovery_errors(g0, res.grasps)
            assert e.wrist_m[0] < 0.01 and e.wrist_deg[0] < 5.0
            ok = e.fingertip_m.max() < 0.005
            if ok:
                for mode in ("protocol", "strict"):
                    assert evaluate_grasps(box_scene, res.grasps, EvalConfig(mode=mode)).records[0].success
            met += ok
        assert met >= 3
        return
    opt = IBSGraspOptimizer(hand)
    res = opt.optimize(determined_inputs(opt, g0), ["box"])
    e = recovery_errors(g0, res.grasps)
    assert e.wrist_m[0] < 0.01 and e.wrist_deg[0] < 5.0
    # Allegro: fingertips within 5 mm at the median and 1 cm at most
    assert np.median(e.fingertip_m) < 0.005 and e.fingertip_m.max() < 0.01


def test_table_penetration_energy_is_the_summed_depth_below_the_raised_plane_and_its_gradient():
    from cadgrasp.stage2 import table_penetration_energy

    R = torch.linalg.qr(torch.randn(3, 3, dtype=D, generator=torch.Generator().manual_seed(0)))[0]
    n, d = R[2], torch.tensor(0.03, dtype=D)  # plane height(p) = n . p + d, any orientation
    up = torch.tensor([[0.01, 0.0, 0.0], [0.0, 0.002, 0.0], [0.0, 0.0, -0.02]], dtype=D)  # heights above it
    heights = torch.tensor([0.01, 0.002, -0.02], dtype=D)
    pts = ((heights - d)[:, None] * n)[None]  # points at exactly those heights
    pts = pts + (torch.cross(n.expand(3, 3), up, dim=-1) * 0.1)[None]  # slide them along the plane
    e = table_penetration_energy(pts, n[None], d[None], margin_m=0.005)
    # depths below height 0.005: 0, 0.003, 0.025, summed
    assert e.item() == pytest.approx(0.003 + 0.025)
    assert table_penetration_energy(pts, n[None], d[None] + 1.0).item() == 0.0  # all far above
    x = pts.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: table_penetration_energy(p, n[None], d[None], 0.005), (x,))


def test_the_table_term_keeps_the_hand_above_the_table(box_case):
    """An IBS frame whose hand side points down into the table (the learned IBS made such candidates): without
    the table term stage 2 follows the contacts under the table top; with it the hand stays above it."""
    from cadgrasp.kinematics.hand_model import transform_link_points as carry

    ibs = box_case.ibs
    T_flip = np.diag([1.0, -1.0, -1.0, 1.0])  # hand side (+z of the IBS frame) turned to point down
    T_flip[2, 3] = 0.03  # the IBS origin 3 cm above the table top
    flipped = SparseIBS(ibs.occupancy, ibs.other, ibs.thumb, T_flip)
    inp = prepare_inputs([IBSCandidate(flipped, box_case.cloud[:0], "complete")], InputConfig(seed=0))
    zmin = {}
    for w in (0.0, 100.0):
        # the rotation prior off: it would hold this flipped frame's palm too, and the term is measured alone
        opt = IBSGraspOptimizer("leap", optimizer_before(OptimizerConfig(weights=EnergyWeights(table=w, rotation=0.0))))
        res = opt.optimize(inp)
        assert ("table" in res.terms) == (w > 0)
        q = torch.as_tensor(res.grasps.q, dtype=torch.float32)
        T = torch.as_tensor(res.grasps.T_table_wrist, dtype=torch.float32)
        zmin[w] = carry(opt.hand.forward_kinematics(q, T), opt.surf_pts, opt.surf_link)[0, :, 2].min().item()
    assert zmin[0.0] < -0.05  # the contacts lie under the table: the official energies go there
    assert zmin[100.0] > 0.0  # above the table top (the margin is 5 mm; the sum allows a few points into it)
    with pytest.raises(ConfigError, match="table_margin_m"):
        OptimizerConfig(table_margin_m=-0.001)


def test_step_adamw_is_torch_adamw_with_steplr_step_for_step():
    """StepAdamW = torch.optim.AdamW(weight_decay 0.01, foreach) + StepLR, equal parameters after every step
    (NaN-free gradients of a non-quadratic loss, three parameter tensors of different shapes, two lr decays)."""
    from cadgrasp.stage2.adamw import StepAdamW

    g = torch.Generator().manual_seed(0)
    start = [torch.randn(5, 3, generator=g), torch.randn(5, 6, generator=g), torch.randn(5, 16, generator=g)]
    ours = [x.clone().requires_grad_(True) for x in start]
    ref = [x.clone().requires_grad_(True) for x in start]
    a = StepAdamW(ours, lr=5e-3, lr_step=7, lr_decay=0.9, weight_decay=0.01)
    b = torch.optim.AdamW(ref, lr=5e-3, weight_decay=0.01, foreach=True)
    sched = torch.optim.lr_scheduler.StepLR(b, step_size=7, gamma=0.9)

    def loss(ps):
        return sum((torch.sin(3 * p) * p.pow(2)).sum() + p.abs().sum() for p in ps)

    for _ in range(20):
        loss(ours).backward()
        a.step()
        b.zero_grad()
        loss(ref).backward()
        b.step()
        sched.step()
        for x, y in zip(ours, ref, strict=True):
            assert torch.equal(x, y)
        assert all(p.grad is None for p in ours)
    assert a.lr == pytest.approx(b.param_groups[0]["lr"], rel=0, abs=0)
    with pytest.raises(RuntimeError, match="gradient"):
        a.step()


@pytest.mark.slow
def test_stage2_does_not_import_torch_dynamo():
    """torch.optim's first step imports torch._dynamo (1.5-2 s once per process); stage 2 must not pay it."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np, torch\n"
        "from cadgrasp.stage2 import IBSGraspOptimizer, IBSInputs, OptimizerConfig\n"
        "g = torch.Generator().manual_seed(0)\n"
        "n = torch.nn.functional.normalize(torch.randn(1, 64, 3, generator=g), dim=-1)\n"
        "inp = IBSInputs(0.03 * torch.randn(1, 64, 3, generator=g), n, 0.03 * torch.randn(1, 8, 3, generator=g),\n"
        "                0.03 * torch.randn(1, 4, 3, generator=g), np.eye(4)[None])\n"
        "r = IBSGraspOptimizer('leap', OptimizerConfig(iterations=4, particles=2)).optimize(inp)\n"
        "assert np.isfinite(r.energy).all()\n"
        "assert 'torch._dynamo' not in sys.modules, 'stage 2 imported torch._dynamo'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_share_out_runs_every_piece_once_in_order():
    from cadgrasp.threads import share_out

    items = list(range(23))
    for n in (1, 2, 5):
        pieces = share_out(lambda k, m: items[k::m], n)
        assert len(pieces) == n and sorted(sum(pieces, [])) == items
        assert pieces == [items[k::n] for k in range(n)]


def test_ibs_shortfall_energy_is_the_summed_shortfall_from_the_margin_and_its_gradient():
    from cadgrasp.stage2.energies import ibs_shortfall_energy

    ibs = torch.tensor(
        [[[x, y, 0.0] for x in np.linspace(-0.05, 0.05, 11) for y in np.linspace(-0.05, 0.05, 11)]], dtype=D
    )
    n = torch.zeros_like(ibs)
    n[..., 2] = 1.0  # hand side is +z
    pts = torch.tensor([[[0.01, 0.0, 0.02], [0.0, 0.02, 0.001], [0.02, 0.01, -0.004]]], dtype=D, requires_grad=True)
    j = torch.cdist(pts, ibs).argmin(-1)
    # 2 mm margin: 0 for the far point, 1 mm short for the one 1 mm above, 6 mm for the one 4 mm below
    assert ibs_shortfall_energy(pts, ibs, n, 0.002, j).item() == pytest.approx(0.007)
    near = torch.tensor([[True, True, False]])
    assert ibs_shortfall_energy(pts, ibs, n, 0.002, j, near).item() == pytest.approx(0.001)
    assert torch.autograd.gradcheck(lambda x: ibs_shortfall_energy(x, ibs, n, 0.002, j), (pts,))


@pytest.mark.slow
def test_the_settling_phase_backs_the_hand_off_the_ibs(box_case):
    """The box grasp's own IBS: after the official phases hand points sit past the IBS; the settling phase
    (SettleConfig) leaves fewer of them there, and less deep, while the contacts hold the hand on the box."""
    from cadgrasp.stage2 import SettleConfig
    from cadgrasp.stage2.energies import ibs_shortfall_energy

    inp = prepare_inputs([box_case], InputConfig(seed=0))
    out = {}
    for it in (0, 30):
        opt = IBSGraspOptimizer("leap", OptimizerConfig(settle=SettleConfig(iterations=it, margin_m=0.002)))
        res = opt.optimize(inp)
        T_ibs_wrist = invert_transform(inp.T_table_ibs[0]) @ res.grasps.T_table_wrist[0]
        poses = opt.hand.forward_kinematics(
            torch.as_tensor(res.grasps.q, dtype=torch.float32), torch.as_tensor(T_ibs_wrist[None], dtype=torch.float32)
        )
        pts = transform_link_points(poses, opt.surf_pts, opt.surf_link)
        d, j = torch.cdist(pts, inp.surface).min(-1)
        depth = -((pts - inp.surface[0, j[0]]) * inp.normals[0, j[0]]).sum(-1)
        on_patch = d < 0.01  # a point centimetres beside the IBS patch is not behind it, whatever its plane says
        out[it] = (depth[on_patch].max().item(), ibs_shortfall_energy(pts, inp.surface, inp.normals, 0.002, j).item())
        assert ("contact" in res.terms) and np.isfinite(res.energy).all()
    assert out[30][1] < 0.5 * out[0][1], out
    assert out[30][0] < out[0][0], out
    with pytest.raises(ConfigError, match="margin_m"):
        SettleConfig(margin_m=-0.001)
