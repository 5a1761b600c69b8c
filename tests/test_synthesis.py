import json
import shutil

import mujoco
import numpy as np
import pytest
import torch

from cadgrasp.data.jobs import file_sha256
from cadgrasp.data.synth import JOB_VERSION as SYNTH_JOB_VERSION
from cadgrasp.data.synth import TIMING_KEYS, SynthRequest, request_grows, rules_before, synthesize_dataset
from cadgrasp.errors import CadGraspError
from cadgrasp.formats import load_grasps, save_scene
from cadgrasp.formats.manifest import config_sha256
from cadgrasp.kinematics import HandModel
from cadgrasp.sim_eval import EvalConfig, evaluate_grasps
from cadgrasp.structures import PrimitiveAsset, Scene, SceneObject
from cadgrasp.synthesis.energies import (
    contact_distance_energy,
    force_closure_energy,
    pad_alignment_energy,
    penetration_energy,
)
from cadgrasp.synthesis.hand_pieces import StaticPoints, build_hand_pieces, points_in_hand
from cadgrasp.synthesis.scene_sdf import (
    build_scene_pieces,
    grouped_sdf,
    hull_feature_points,
    object_sdf,
    scene_penetration,
)
from cadgrasp.synthesis.synthesizer import GraspSynthesizer, SynthConfig
from cadgrasp.synthesis.validate import RobustnessConfig, ValidationConfig
from conftest import assert_same_grasps, tiny_synth_request

D = torch.float64
ONE = np.array([1.0, 0, 0, 0])


def _obj(name, kind, size, pos, quat=ONE):
    return SceneObject(name, PrimitiveAsset(kind, size), np.array(pos, float), np.asarray(quat, float))


def test_force_closure_zero_for_antipodal_pair_on_a_sphere():
    c = torch.zeros(3, dtype=D)
    x = torch.tensor([[[0.03, 0, 0], [-0.03, 0, 0]]], dtype=D, requires_grad=True)
    n = x.detach() / 0.03
    mask = torch.ones(1, 2, dtype=torch.bool)
    assert force_closure_energy(x, n, c, mask).item() == pytest.approx(0.0, abs=1e-20)
    same_side = torch.tensor([[[0.03, 0, 0], [0.03, 0.001, 0]]], dtype=D)
    assert force_closure_energy(same_side, same_side / 0.03, c, mask).item() > 3.0  # two forces add up
    # an off-centre pair: forces balance, torques do not
    n2 = torch.tensor([[[1.0, 0, 0], [-1.0, 0, 0]]], dtype=D)
    x2 = torch.tensor([[[0.03, 0.01, 0], [-0.03, -0.01, 0]]], dtype=D, requires_grad=True)
    assert force_closure_energy(x2, n2, c, mask).item() > 0.1
    assert torch.autograd.gradcheck(lambda p: force_closure_energy(p, n2, c, mask), (x2,))
    # inactive contacts do not count
    assert force_closure_energy(same_side, same_side / 0.03, c, torch.tensor([[True, False]])).item() == (
        pytest.approx(1.0)
    )


def test_distance_alignment_and_penetration_energies():
    sdf = torch.tensor([[0.002, -0.001, 0.05]], dtype=D, requires_grad=True)
    mask = torch.tensor([[True, True, False]])
    assert contact_distance_energy(sdf, mask).item() == pytest.approx(0.003)
    assert torch.autograd.gradcheck(lambda s: contact_distance_energy(s, mask), (sdf,))
    pad = torch.tensor([[[0, 0, -1.0], [1.0, 0, 0], [0, 0, 1.0]]], dtype=D)
    obj = torch.tensor([[[0, 0, 1.0], [0, 0, 1.0], [0, 0, 1.0]]], dtype=D)
    assert pad_alignment_energy(pad, obj, mask).item() == pytest.approx(0.5)  # facing: 0, perpendicular: 0.5
    assert penetration_energy(torch.tensor([[0.0, 0.001, 0.002]])).item() == pytest.approx(0.003)


def _mj_point_distance(m: mujoco.MjModel, d: mujoco.MjData, geom: int, probe: int, x: np.ndarray) -> float:
    """Reference SDF: MuJoCo's exact distance from geom to a tiny probe sphere at x, plus its radius."""
    d.geom_xpos[probe] = x  # only the probe moves; everything else keeps its kinematics
    return mujoco.mj_geomDistance(m, d, geom, probe, 0.1, None) + m.geom_size[probe, 0]


def test_scene_sdf_matches_mujoco_distances():
    objs = [
        _obj("box", "box", (0.02, 0.03, 0.04), (0, 0, 0.04), (0.92, 0, 0, 0.39)),
        _obj("ball", "sphere", (0.03,), (0.1, 0, 0.03)),
        _obj("can", "cylinder", (0.03, 0.05), (0.2, 0, 0.05), (0.7071, 0.7071, 0, 0)),
        _obj("pill", "capsule", (0.02, 0.03), (0.3, 0, 0.05)),
    ]
    scene = Scene(objs)
    pieces = build_scene_pieces(scene, samples_per_object=200)
    spec = mujoco.MjSpec()
    from cadgrasp.scenes.mjcf_scene import add_objects

    add_objects(spec, scene, 1, 1, [0.02, 1.0])
    probe_body = spec.worldbody.add_body(name="probe", mocap=True)
    probe_body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[1e-4, 0, 0], contype=0, conaffinity=0)
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    probe = m.ngeom - 1
    rng = np.random.default_rng(0)
    for i, o in enumerate(objs):
        x = o.position + rng.uniform(-0.06, 0.06, (40, 3))
        mine = object_sdf(pieces, torch.tensor(x, dtype=torch.float32)[None], i)[0][0].numpy()
        ref = np.array([_mj_point_distance(m, d, i, probe, p) for p in x])
        np.testing.assert_allclose(mine, ref, atol=2e-4, err_msg=o.name)
    # penetration: positive exactly inside (centres), zero outside, the table counts
    pts = torch.tensor([[[0, 0, 0.04], [0.1, 0, 0.03], [0.5, 0.5, 0.1], [0.5, 0.5, -0.01]]])
    pen = scene_penetration(pieces, pts)[0].numpy()
    np.testing.assert_allclose(pen, [0.02, 0.03, 0.0, 0.01], atol=1e-6)


def test_grouped_sdf_and_scene_penetration_match_the_per_point_reference():
    """The per-piece grouping (one product per piece, no gathered planes) against the per-point formulas and
    a sum over every piece, values and gradients, on a scene with every primitive kind, then on mesh hulls."""
    from cadgrasp.synthesis.scene_sdf import local_sdf, piece_sdf

    objs = [
        _obj("box", "box", (0.02, 0.03, 0.04), (0, 0, 0.04), (0.92, 0, 0, 0.39)),
        _obj("ball", "sphere", (0.03,), (0.1, 0, 0.03)),
        _obj("can", "cylinder", (0.03, 0.05), (0.2, 0, 0.05), (0.7071, 0.7071, 0, 0)),
        _obj("pill", "capsule", (0.02, 0.03), (0.3, 0, 0.05)),
        _obj("egg", "ellipsoid", (0.02, 0.03, 0.025), (0.4, 0, 0.03)),
    ]
    pieces = build_scene_pieces(Scene(objs), samples_per_object=50, device="cpu")
    G = len(pieces.kind)
    rng = np.random.default_rng(1)
    g = torch.as_tensor(rng.integers(0, G, 600))
    x = (pieces.centre[g] + torch.as_tensor(rng.uniform(-0.06, 0.06, (600, 3)), dtype=torch.float32)).double()
    x.requires_grad_(True)
    P = {k: getattr(pieces, k).double() for k in ("centre", "rotation", "size", "planes")}
    local = (P["rotation"][g].transpose(1, 2) @ (x - P["centre"][g]).unsqueeze(-1)).squeeze(-1)
    ref = local_sdf(pieces.kind[g], P["planes"][g], P["size"][g], local)
    (gx_ref,) = torch.autograd.grad(ref.square().sum(), x)
    mine = grouped_sdf(pieces.kind, P["planes"], P["size"], g, x, P["centre"], P["rotation"])
    (gx,) = torch.autograd.grad(mine.square().sum(), x)
    torch.testing.assert_close(mine, ref, rtol=0, atol=1e-12)
    torch.testing.assert_close(gx, gx_ref, rtol=0, atol=1e-12)
    # scene_penetration (bounding-sphere pairs) against every piece for every point, with a margin
    pts = torch.as_tensor(rng.uniform([-0.05, -0.05, -0.01], [0.45, 0.05, 0.1], (2, 300, 3)), dtype=torch.float32)
    pen = scene_penetration(pieces, pts, margin_m=0.003)
    flat = pts.reshape(-1, 3)
    allg = torch.arange(G).repeat_interleave(len(flat))
    every = torch.relu(0.003 - piece_sdf(pieces, flat.repeat(G, 1), allg)).reshape(G, -1).sum(0)
    every = every + torch.relu(0.003 - flat[:, 2])
    torch.testing.assert_close(pen.reshape(-1), every, rtol=0, atol=1e-7)
    assert (pen > 0).sum() > 20  # the points do reach into the pieces
    # polytopes (meshes): hulls of random point clouds, padded to one plane count
    from cadgrasp.synthesis.scene_sdf import POLYTOPE, _hull_planes, pad_planes

    hulls = [_hull_planes(rng.normal(size=(n, 3)) * 0.02) for n in (8, 20, 40)]
    planes = torch.as_tensor(pad_planes(hulls))
    kind = torch.full((3,), POLYTOPE)
    g = torch.as_tensor(rng.integers(0, 3, 500))
    p = torch.as_tensor(rng.uniform(-0.05, 0.05, (500, 3)))
    ref = local_sdf(kind[g], planes[g], torch.zeros(500, 3, dtype=p.dtype), p)
    torch.testing.assert_close(
        grouped_sdf(kind, planes, torch.zeros(3, 3, dtype=p.dtype), g, p), ref, rtol=0, atol=1e-12
    )
    assert (ref < 0).sum() > 10


def test_reused_candidate_pairs_give_the_same_penetration():
    """NearPairs (the scene penetration's candidate pairs carried across an optimizer's steps) against a full
    search at every call: the same depths and gradients bit for bit, along a walk of small steps with one jump,
    with fewer searches than calls."""
    from cadgrasp.synthesis.scene_sdf import NearPairs

    objs = [
        _obj("box", "box", (0.02, 0.03, 0.04), (0, 0, 0.04), (0.92, 0, 0, 0.39)),
        _obj("ball", "sphere", (0.03,), (0.06, 0.02, 0.03)),
        _obj("can", "cylinder", (0.03, 0.05), (-0.05, 0.04, 0.05), (0.7071, 0.7071, 0, 0)),
    ]
    pieces = build_scene_pieces(Scene(objs), samples_per_object=50, device="cpu")
    rng = np.random.default_rng(3)
    pts = torch.as_tensor(rng.uniform([-0.1, -0.05, -0.01], [0.1, 0.1, 0.1], (4, 200, 3)), dtype=torch.float32)
    near = NearPairs(slack_m=0.01)
    for step in range(12):
        # a hand-like step: the particle moves by ~1 mm as a whole, its points a little each; one jump of 8 cm
        shift = rng.normal(0, 0.08 if step == 7 else 0.001, (4, 1, 3)) + rng.normal(0, 2e-4, pts.shape)
        pts = pts + torch.as_tensor(shift, dtype=torch.float32)
        a, b = pts.clone().requires_grad_(True), pts.clone().requires_grad_(True)
        full = scene_penetration(pieces, a, margin_m=0.003)
        reused = scene_penetration(pieces, b, margin_m=0.003, near=near)
        assert torch.equal(full, reused)
        (ga,) = torch.autograd.grad(full.square().sum(), a)
        (gb,) = torch.autograd.grad(reused.square().sum(), b)
        assert torch.equal(ga, gb)
        assert (full > 0).sum() > 10  # the points do reach into the pieces
    assert near.calls == 12 and 2 <= near.searches < 12


@pytest.mark.slow
def test_reused_pairs_give_the_same_points_in_hand():
    """points_in_hand with NearPairs (the hand pieces' sphere search carried across steps) against a full search
    at every call: the same depths and joint gradients bit for bit while the hand moves, fewer searches."""
    from cadgrasp.synthesis.scene_sdf import NearPairs

    hm = HandModel("leap")
    hp = build_hand_pieces(hm)
    rng = np.random.default_rng(5)
    T = torch.eye(4).repeat(3, 1, 1)
    q0 = hm.default_q(3)
    origins = hm.forward_kinematics(q0, T)[0, :, :3, 3].numpy()
    cloud = origins[rng.integers(0, len(origins), 4000)] + rng.normal(0, 0.02, (4000, 3))
    pts = StaticPoints(cloud)
    near = NearPairs(slack_m=0.01)
    hits = 0
    for step in range(10):
        T[:, :3, 3] += torch.as_tensor(rng.normal(0, 0.04 if step == 6 else 0.001, (3, 3)), dtype=torch.float32)
        q0 = q0 + torch.as_tensor(rng.normal(0, 0.005, q0.shape), dtype=torch.float32)
        a, b = q0.clone().requires_grad_(True), q0.clone().requires_grad_(True)
        full = points_in_hand(hp, hm.forward_kinematics(a, T), pts, 0.002)
        reused = points_in_hand(hp, hm.forward_kinematics(b, T), pts, 0.002, near=near)
        assert torch.equal(full, reused)
        (ga,) = torch.autograd.grad(full.sum(), a)
        (gb,) = torch.autograd.grad(reused.sum(), b)
        assert torch.equal(ga, gb)
        hits += int((full > 0).sum())
    assert hits > 100  # the cloud does reach into the hand
    assert near.calls == 10 and 2 <= near.searches < 10


@pytest.mark.slow
def test_synthesis_is_the_same_with_and_without_reused_pairs(box_scene):
    """A descent that reuses the penetration's candidate pairs (the default) makes the same candidates."""
    cfg = SynthConfig(iterations=30)
    out = []
    for slack in (0.0, GraspSynthesizer.pair_slack_m):
        syn = GraspSynthesizer("leap", cfg)
        syn.pair_slack_m = slack
        out.append(syn.synthesize(box_scene, 0, 8, seed=4).grasps)
    assert np.array_equal(out[0].T_table_wrist, out[1].T_table_wrist)
    assert np.array_equal(out[0].q, out[1].q)
    assert np.array_equal(out[0].score, out[1].score)


def test_hull_features_of_a_cube():
    cube = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * 0.01
    f = hull_feature_points(cube, spacing_m=0.005)
    assert len(f) == 8 + 12 * 3  # corners, then 3 points inside each 2 cm edge; face diagonals are no creases
    on_edge = (np.isclose(np.abs(f), 0.01).sum(1)) >= 2
    assert on_edge.all()


@pytest.mark.parametrize("hand", ["leap", "allegro"])
def test_points_in_hand_match_mujoco(hand):
    from cadgrasp.kinematics.mjcf import load_hand_spec

    hm = HandModel(hand, dtype=D)
    hp = build_hand_pieces(hm)
    spec = load_hand_spec(hm.spec)
    body = spec.worldbody.add_body(name="probe", mocap=True)
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[1e-4, 0, 0], contype=0, conaffinity=0)
    mm = spec.compile()
    dd = mujoco.MjData(mm)
    probe = mm.ngeom - 1
    q = np.random.default_rng(0).uniform(hm.q_lower.numpy(), hm.q_upper.numpy())
    dd.qpos[:7] = [0, 0, 0, 1, 0, 0, 0]  # the free root at the identity
    for i, name in enumerate(hm.spec.joint_names):
        dd.qpos[mm.jnt_qposadr[mm.joint(name).id]] = q[i]
    mujoco.mj_kinematics(mm, dd)
    poses = hm.forward_kinematics(torch.tensor(q)[None], torch.eye(4, dtype=D)[None])
    geoms = [g for g in range(mm.ngeom - 1) if mm.geom_contype[g] or mm.geom_conaffinity[g]]
    rng = np.random.default_rng(1)
    # points near the hand's geoms
    x = np.concatenate([dd.geom_xpos[g] + rng.uniform(-0.02, 0.02, (30, 3)) for g in geoms[::3]])
    mine = points_in_hand(hp, poses, StaticPoints(x, dtype=D))[0].numpy()
    ref = np.array([min(_mj_point_distance(mm, dd, g, probe, p) for g in geoms) for p in x])
    assert np.all(mine[ref < -1e-3] > 0)  # every point MuJoCo finds inside the hand is caught
    # none outside; curved hulls keep 32 facet planes (a slightly larger polytope, conservative)
    assert np.all(mine[ref > 2e-3] == 0)
    deep = ref < -1e-3
    assert np.all(mine[deep] >= -ref[deep] - 1e-4)  # depth summed over pieces: at least the true depth


@pytest.mark.slow
def test_synthesis_on_a_box_yields_validated_grasps(box_scene):
    syn = GraspSynthesizer("leap", SynthConfig(iterations=100))
    res = syn.synthesize(box_scene, "box", 6, seed=0)
    assert len(res.grasps) == 6 and res.grasps.target == ["box"] * 6
    assert np.all(np.isfinite(res.terms["total"]))
    # the contact phase: active fingers end within 2 mm of the box, none deeper than 2 mm, unless closing further
    # would push them into another finger (the guard, ContactConfig.self_penetration_max_m): then the hand clears
    # itself
    from cadgrasp.synthesis.contact import ContactModel
    from cadgrasp.synthesis.validate import GraspValidator

    assert np.all(np.isnan(res.contact_gap_m[~res.contact_mask]))
    touching = np.all(np.where(res.contact_mask, np.abs(res.contact_gap_m) <= 0.002, True), axis=1)
    assert touching.sum() >= 3, res.contact_gap_m
    cm = ContactModel(box_scene, "leap")
    for i in np.flatnonzero(~touching):
        assert cm.self_penetration(res.grasps.T_table_wrist[i], res.grasps.q[i]) <= 0.001
    two = ValidationConfig(robustness=RobustnessConfig(n=2, k=2))  # the default n = 4 doubles this test's time
    v = GraspValidator(box_scene, "leap", two).validate(res.grasps, res.contact_mask, seed=0, round=0)
    assert v.keep.sum() >= 1
    kept = res.grasps.subset(np.flatnonzero(v.keep))
    assert np.all(v.penetration_m[v.keep] < 0.002) and np.all(v.pregrasp_clearance_m[v.keep] > 0.0025)
    assert np.all(v.strict_success[v.keep]) and np.all(v.robust[v.keep])
    assert np.all(v.strict_held[v.keep]) and np.all(v.strict_target_lifted[v.keep])  # the evaluator's own fields
    assert np.all(v.perturb_success_strict[v.keep] == 2) and np.all(v.perturb_success_protocol[v.keep] <= 2)
    assert all(r.success for r in evaluate_grasps(box_scene, kept, EvalConfig()).records)  # re-evaluation agrees
    # in chunks, stopping at the first kept one: the same first grasp, the same verdicts up to its chunk, the rest
    # skipped (not simulated); each candidate's verdict (perturbations included) depends on it alone
    from cadgrasp.synthesis.validate import SKIPPED

    first = int(np.flatnonzero(v.keep)[0])
    end = (first // 2 + 1) * 2  # the end of the chunk of 2 that holds it
    v1 = GraspValidator(box_scene, "leap", two).validate_first(res.grasps, 1, res.contact_mask, 0, 0, chunk=2)
    assert np.flatnonzero(v1.keep)[:1].tolist() == [first] and v1.reason[end:] == [SKIPPED] * (6 - end)
    assert v1.reason[:end] == v.reason[:end] and v1.simulated <= v.simulated
    same = ("contact_gap_m", "penetration_m", "lift_height_m", "perturb_success_strict", "perturb_success_protocol")
    for name in same:
        np.testing.assert_array_equal(getattr(v1, name)[:end], getattr(v, name)[:end])
    assert np.all(v1.perturb_success_strict[end:] == -1) and not v1.keep[end:].any()


def test_synthesis_rejects_bad_targets(box_scene):
    syn = GraspSynthesizer("leap", SynthConfig(iterations=1))
    with pytest.raises(ValueError, match="not an object"):
        syn.synthesize(box_scene, "mug", 2)
    with pytest.raises(ValueError, match="n must be"):
        syn.synthesize(box_scene, 0, 0)
    with pytest.raises(ValueError):
        SynthConfig(init_gap_m=(0.05, 0.01))
    with pytest.raises(CadGraspError, match="unknown"):
        SynthRequest(hand="shadow")
    with pytest.raises(CadGraspError):
        SynthRequest(grasps_per_object=0)


def _folder(tmp_path, box_scene):
    tmp_path.mkdir(parents=True, exist_ok=True)
    save_scene(box_scene, tmp_path / "box_a.json")
    save_scene(Scene([_obj("can", "cylinder", (0.025, 0.05), (0.0, 0, 0.05))], name="can"), tmp_path / "two_b.json")
    return tmp_path


TINY = tiny_synth_request()


def _content(folder):
    out = {}
    for f in sorted((folder / "grasps").glob("*.npz")):
        g = load_grasps(f)
        out[f.name] = (g.T_table_wrist, g.q, g.point, g.target, {k: v.tolist() for k, v in g.extras.items()})
    scenes = json.loads((folder / "grasps" / "manifest.json").read_text())["scenes"]
    for s in scenes.values():
        for k in TIMING_KEYS:
            s["stats"].pop(k)
    return out, scenes


def test_synth_totals_count_cpu_seconds_only_over_the_scenes_that_recorded_them():
    from cadgrasp.data.synth import synth_totals

    def scene(kept, rejected, **t):
        base = {"candidates": 10, "kept": kept, "objects": 1, "strict_success": kept, "kept_per_object": {"o": kept}}
        return base | {"rejected": {"dropped": rejected}, "optimize_s": 1.0, "simulate_s": 1.0} | t

    old = scene(4, 2)  # made before cpu_s was recorded
    new = [scene(3, 5, cpu_s=1.5), scene(6, 4, cpu_s=3.0)]
    t = synth_totals({"a": old, "b": new[0], "c": new[1]}, "leap")
    assert t["kept"] == 13 and t["cpu_s_scenes"] == 2 and t["cpu_s"] == 4.5
    assert t["kept_per_process_cpu_hour"] == pytest.approx(3600 * 9 / 4.5)
    assert t["validated_per_process_cpu_hour"] == pytest.approx(3600 * (5 + 6) / 4.5)
    assert t["kept_per_cpu_hour"] == pytest.approx(3600 * 13 / 6.0)  # wall seconds, every scene
    assert synth_totals({"a": old}, "leap")["kept_per_process_cpu_hour"] is None


@pytest.mark.slow
def test_dataset_resume_gives_the_same_files(tmp_path, box_scene, monkeypatch):
    a = _folder(tmp_path / "a", box_scene)
    s = synthesize_dataset(a, TINY)
    assert s["scenes"] == 2 and s["candidates"] == 2 * 3 and s["scenes_skipped"] == 0
    m = json.loads((a / "grasps" / "manifest.json").read_text())
    assert m["format"] == "cadgrasp.job" and m["job"] == "synth" and m["config"]["hand"] == "leap"
    assert m["summary"]["code_versions"] and (a / "grasps" / "config.json").is_file()
    # every scene records its CPU seconds (process time, all threads), and the summary rates count them
    assert all(e["stats"]["cpu_s"] > 0 for e in m["scenes"].values())
    assert m["summary"]["cpu_s_scenes"] == 2 and m["summary"]["cpu_s"] > 0
    assert m["summary"]["kept_per_process_cpu_hour"] == pytest.approx(3600 * s["kept"] / m["summary"]["cpu_s"], 0.01)
    # interrupted after the first scene, then resumed
    b = _folder(tmp_path / "b", box_scene)
    import cadgrasp.data.synth as ds

    real = ds.synthesize_scene
    calls = []

    def flaky(scene, *args, **kw):
        calls.append(scene.name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(scene, *args, **kw)

    monkeypatch.setattr(ds, "synthesize_scene", flaky)
    with pytest.raises(KeyboardInterrupt):
        synthesize_dataset(b, TINY)
    monkeypatch.setattr(ds, "synthesize_scene", real)
    assert (b / "grasps" / "box_a.npz").is_file() and not (b / "grasps" / "two_b.npz").exists()
    s2 = synthesize_dataset(b, TINY)
    assert s2["scenes_skipped"] == 1
    ca, cb = _content(a), _content(b)
    assert ca[1] == cb[1]
    assert_same_grasps(ca[0], cb[0])
    # validating one candidate at a time and stopping at each object's cap keeps the same grasps as validating all
    from cadgrasp.synthesis.validate import GraspValidator

    c = _folder(tmp_path / "c", box_scene)
    chunked = GraspValidator.validate_first
    one_by_one = lambda self, *a, **kw: chunked(self, *a, **{**kw, "chunk": 1})  # noqa: E731
    monkeypatch.setattr(GraspValidator, "validate_first", one_by_one)
    s3 = synthesize_dataset(c, TINY)
    assert s3["skipped"] > 0 and s3["kept"] == s["kept"] and s3["candidates"] == s["candidates"]
    cc = _content(c)
    assert_same_grasps(ca[0], cc[0])
    # other settings in the same folder: a clear error, nothing overwritten
    with pytest.raises(CadGraspError, match="other settings .*grasps_per_object.*--overwrite"):
        synthesize_dataset(b, SynthRequest("leap", grasps_per_object=3, batch=3, max_rounds=1))


@pytest.mark.slow
def test_a_grown_folder_keeps_its_scenes_whose_grasps_are_among_the_larger_requests(tmp_path, box_scene):
    from dataclasses import replace

    small, large = replace(TINY, grasps_per_object=1), replace(TINY, grasps_per_object=3)
    d = SynthRequest.to_dict
    assert request_grows(d(small), d(large)) and request_grows(d(small), d(replace(small, max_rounds=2)))
    assert not request_grows(d(large), d(small)) and not request_grows(d(small), d(replace(large, seed=4)))
    assert not request_grows(d(small), d(replace(large, synth=SynthConfig(iterations=41))))
    assert not request_grows({"hand": "leap", "batch": "x"}, d(large))  # unreadable: no growth
    a = _folder(tmp_path / "a", box_scene)
    (a / "box_a.json").rename(tmp_path / "box_a.json")
    s1 = synthesize_dataset(a, small)
    before = (a / "grasps" / "two_b.npz").read_bytes()
    (tmp_path / "box_a.json").rename(a / "box_a.json")
    with pytest.raises(CadGraspError, match="pass --grow to keep its 1 finished scenes"):
        synthesize_dataset(a, large)
    s2 = synthesize_dataset(a, large, grow=True)
    assert (s2["scenes_skipped"], s2["scenes_done"]) == (1, 1)
    assert (a / "grasps" / "two_b.npz").read_bytes() == before  # kept, not redone
    m = json.loads((a / "grasps" / "manifest.json").read_text())
    sha_small = config_sha256("synth", SYNTH_JOB_VERSION, small)
    assert m["config_sha256"] == config_sha256("synth", SYNTH_JOB_VERSION, large)
    assert m["scenes"]["two_b"]["config_sha256"] == sha_small and "config_sha256" not in m["scenes"]["box_a"]
    assert list(m["earlier_configs"]) == [sha_small]
    from cadgrasp.data.info import InfoConfig, dataset_info

    info = dataset_info(a, InfoConfig(ibs=False))
    assert [(r["scenes"], r["grasps_per_object"], r["current"]) for r in info["synth_requests"]] == [
        (1, 1, False),
        (1, 3, True),
    ]
    assert any("grown" in n for n in info["notes"])
    # the same scenes made with the larger request from the start: the grown scene is the same, and the kept
    # one's grasps are among the larger request's (same round, candidate, pose and joints)
    b = _folder(tmp_path / "b", box_scene)
    s3 = synthesize_dataset(b, large)
    assert s2["kept"] == s1["kept"] + len(load_grasps(b / "grasps" / "box_a.npz"))
    assert (a / "grasps" / "box_a.npz").read_bytes() == (b / "grasps" / "box_a.npz").read_bytes()
    ga, gb = load_grasps(a / "grasps" / "two_b.npz"), load_grasps(b / "grasps" / "two_b.npz")
    assert 1 <= len(ga) < len(gb) <= s3["kept"]

    def key(g, i):
        return (g.target[i], int(g.extras["round"][i]), int(g.extras["candidate"][i]))

    in_b = {key(gb, j): j for j in range(len(gb))}
    for i in range(len(ga)):
        j = in_b[key(ga, i)]
        np.testing.assert_array_equal(ga.T_table_wrist[i], gb.T_table_wrist[j])
        np.testing.assert_array_equal(ga.q[i], gb.q[j])


@pytest.mark.slow
def test_merging_a_side_folder_gives_what_one_run_in_place_gives(tmp_path, box_scene):
    from dataclasses import replace

    from cadgrasp.data.jobs import JobRunner
    from cadgrasp.data.layout import DatasetLayout
    from cadgrasp.data.merge import merge_synth
    from cadgrasp.data.synth import request_grows
    from cadgrasp.formats.manifest import save_job_manifest

    full = _folder(tmp_path / "full", box_scene)
    synthesize_dataset(full, TINY)
    mf = json.loads((full / "grasps" / "manifest.json").read_text())

    def dest_without_two_b(name):  # DEST finished box_a itself; two_b is still to do there
        d = tmp_path / name
        shutil.copytree(full, d)
        m = json.loads((d / "grasps" / "manifest.json").read_text())
        del m["scenes"]["two_b"]
        save_job_manifest(d / "grasps" / "manifest.json", m)
        (d / "grasps" / "two_b.npz").unlink()
        return d

    side = tmp_path / "side"  # a side folder with copies of the scene files that finished both
    shutil.copytree(full, side)
    dest = dest_without_two_b("dest")
    assert merge_synth(side, dest, dry_run=True)["merged"] == ["two_b"] and not (dest / "grasps/two_b.npz").exists()
    out = merge_synth(side, dest)
    assert (out["merged"], out["already"], out["refused"]) == (["two_b"], ["box_a"], {})
    md = json.loads((dest / "grasps" / "manifest.json").read_text())
    assert md["scenes"] == mf["scenes"] and md["summary"] == mf["summary"] and out["grasps"] == mf["summary"]["kept"]
    assert (dest / "grasps/two_b.npz").read_bytes() == (full / "grasps/two_b.npz").read_bytes()
    assert merge_synth(side, dest)["merged"] == []  # rerun: nothing more
    # refused, with the reason: another scene file in DEST, a changed grasp file in SRC, other settings
    for case in ("scene", "output", "settings"):
        d, s = dest_without_two_b(f"dest_{case}"), tmp_path / f"side_{case}"
        shutil.copytree(side, s)
        if case == "scene":
            (d / "two_b.json").write_text((d / "two_b.json").read_text().replace('"can"', '"tin"'))
        elif case == "output":
            (s / "grasps/two_b.npz").write_bytes(b"junk")
        else:
            m = json.loads((s / "grasps/manifest.json").read_text())
            m["scenes"]["two_b"]["config_sha256"] = "0" * 64
            save_job_manifest(s / "grasps/manifest.json", m)
        out = merge_synth(s, d)
        assert out["merged"] == [] and not (d / "grasps/two_b.npz").exists()
        why = {"scene": "not the scene SRC synthesized", "output": "missing or changed", "settings": "never"}
        assert why[case] in out["refused"]["two_b"], out["refused"]
    # DEST grown since SRC was made: SRC's scenes merge, named with the request they were made with
    d = dest_without_two_b("dest_grown")
    large = replace(TINY, grasps_per_object=3)
    lay = DatasetLayout(d)
    JobRunner(lay, "synth", SYNTH_JOB_VERSION, large, [], grows=request_grows, grow=True).flush()
    assert merge_synth(side, d)["merged"] == ["two_b"]
    m = json.loads((d / "grasps/manifest.json").read_text())
    assert m["scenes"]["two_b"]["config_sha256"] == mf["config_sha256"] == m["scenes"]["box_a"]["config_sha256"]
    with pytest.raises(CadGraspError, match="no synthesized grasps"):
        merge_synth(tmp_path / "nowhere", d)


def test_dataset_errors(tmp_path):
    with pytest.raises(CadGraspError, match="no scene files"):
        synthesize_dataset(tmp_path, TINY)
    shutil.rmtree(tmp_path)


def test_committed_training_set_is_consistent():
    from pathlib import Path

    from cadgrasp.formats import load_scene

    root = Path(__file__).parents[1] / "data" / "train_small"
    m = json.loads((root / "grasps" / "manifest.json").read_text())
    assert m["format"] == "cadgrasp.job" and m["config"]["hand"] == "leap"
    # made before the contact phase and the strict / robustness filters (issue 12): today's default request
    # differs, so a resume there is refused rather than mixing grasps of two pipelines
    assert "contact" not in m["config"]["synth"]
    assert m["config_sha256"] != config_sha256("synth", SYNTH_JOB_VERSION, SynthRequest())
    total = 0
    for stem, entry in m["scenes"].items():
        stats = entry["stats"]
        assert entry["outputs"] == {f"grasps/{stem}.npz": file_sha256(root / "grasps" / f"{stem}.npz")}
        scene = load_scene(root / f"{stem}.json")
        g = load_grasps(root / "grasps" / f"{stem}.npz")
        assert len(g) == stats["kept"] == sum(stats["kept_per_object"].values())
        assert set(g.target) <= set(scene.object_names()) and np.all(np.isfinite(g.point))
        assert g.extras["success_protocol"].all() and np.all(g.extras["penetration_m"] < 0.002)
        assert np.all(g.extras["pregrasp_clearance_m"] > 0.0025)
        total += len(g)
    assert total == m["summary"]["kept"] == 509


def test_data_train_and_test_are_brought_under_todays_rules():
    """data/train and data/test were synthesized before the judge's grasp-pose rules (``rules_before``; their
    validation ran the stiff wrist, which the synthesis defaults keep) and are brought under them by ``cadgrasp data
    repair``, scene by scene (resumable). A repaired scene's entry names the request it was made with and its
    repair; once every scene is repaired the job's config is that request with today's validation and synthesizer,
    so ``cadgrasp synth data/train --batch 64 --max-rounds 1 --grasps-per-object 64 --grow`` continues it, and the
    scenes it makes name no other request. data/test is repaired; data/train may still be on its way (its unrepaired
    scenes keep the files they had)."""
    from pathlib import Path

    from cadgrasp.configs import config_from_dict, config_to_dict
    from cadgrasp.data.repair import RepairConfig, repaired_request
    from cadgrasp.data.synth import SynthRequest as Req

    made = {
        "test": rules_before(Req(batch=64, max_rounds=1)),
        "train": rules_before(Req(batch=64, max_rounds=1, grasps_per_object=64)),  # grown from the test request
    }
    for name in ("train", "test"):
        root = Path(__file__).parents[1] / "data" / name
        m = json.loads((root / "grasps" / "manifest.json").read_text())
        old = config_sha256("synth", SYNTH_JOB_VERSION, made[name])
        assert m["repair"]["made_with"] == old and old in m["earlier_configs"], name
        assert m["repair"]["config_sha256"] == config_sha256("repair", 1, RepairConfig())
        repaired = [s for s, e in m["scenes"].items() if "repair" in e]
        assert repaired and all(m["scenes"][s]["config_sha256"] in m["earlier_configs"] for s in repaired)
        for s, e in m["scenes"].items():  # every file is the one its entry names, repaired or not
            assert e["outputs"] == {f"grasps/{s}.npz": file_sha256(root / "grasps" / f"{s}.npz")}, (name, s)
        # scenes synthesized since, with the folder's request (today's rules): an entry names no other request
        current = [s for s, e in m["scenes"].items() if "repair" not in e and "config_sha256" not in e]
        if len(repaired) + len(current) == len(m["scenes"]):
            new = repaired_request(made[name], RepairConfig())
            assert config_from_dict(Req, m["config"]) == new and m["config_sha256"] == config_sha256(
                "synth", SYNTH_JOB_VERSION, Req(batch=64, max_rounds=1, grasps_per_object=made[name].grasps_per_object)
            )
            assert config_from_dict(Req, m["config"]).validation.strict.wrist_stiffness_n_m is None
        else:  # on its way: the config is still the one it was made with
            assert name == "train" and m["config_sha256"] == old
    # the legacy value is left out, any other written; a dict without the field reads as the legacy value
    assert "wrist_stiffness_n_m" not in config_to_dict(EvalConfig(wrist_stiffness_n_m=None))
    assert config_to_dict(EvalConfig())["wrist_stiffness_n_m"] == 800.0
    assert config_from_dict(EvalConfig, config_to_dict(EvalConfig())) == EvalConfig()
    assert config_from_dict(EvalConfig, {"mode": "strict"}).wrist_stiffness_n_m is None


@pytest.mark.gpu
def test_synthesis_on_cuda_matches_the_cpu_path(box_scene):
    res = GraspSynthesizer("leap", SynthConfig(iterations=20), device="cuda").synthesize(box_scene, 0, 4, seed=1)
    ref = GraspSynthesizer("leap", SynthConfig(iterations=20)).synthesize(box_scene, 0, 4, seed=1)
    assert np.all(np.isfinite(res.terms["total"]))
    np.testing.assert_allclose(res.grasps.T_table_wrist[:, :3, 3], ref.grasps.T_table_wrist[:, :3, 3], atol=5e-3)


# -- issue 12: touching contacts, exact gaps, robustness -------------------------------------------------------


def _opened_box_grasp(box_scene, box_grasps, opening_rad, thumb_press_rad=0.0):
    """The bundled LEAP box grasp with the index finger opened by ``opening_rad`` at MCP and PIP, and the thumb's
    last joint closed by ``thumb_press_rad`` (0.2 rad presses its pad 3.8 mm into the box)."""
    g = box_grasps["leap"].subset([0])
    g.target = ["box"]
    q = g.q.copy()
    names = list(g.joint_names)
    for j in ("if_mcp", "if_pip"):
        q[0, names.index(j)] -= opening_rad
    q[0, names.index("th_ipl")] += thumb_press_rad
    g.q = q
    return g


FINGERS = np.array([[True, True, True, False]])  # thumb, index, middle


def test_contact_phase_closes_an_open_finger_onto_the_box(box_scene, box_grasps):
    from cadgrasp.synthesis.contact import ContactModel

    cm = ContactModel(box_scene, "leap")
    g = _opened_box_grasp(box_scene, box_grasps, 0.1, thumb_press_rad=0.2)
    before = cm.gaps(g, FINGERS)[0]
    assert 0.003 < before[1] < 0.02  # the index finger starts millimetres away
    assert before[0] < -0.002  # and the thumb > 2 mm inside the box
    q, after = cm.close(g, FINGERS)
    assert np.all(after[0, :3] <= 0.002) and np.all(after[0, :3] >= -0.002), after
    assert np.isnan(after[0, 3])  # the ring finger is not active ...
    np.testing.assert_array_equal(q[0, 8:12], g.q[0, 8:12])  # ... and does not move
    g.q = q
    np.testing.assert_allclose(cm.gaps(g, FINGERS), after)  # the reported gaps are those of the returned joints


def _box_distance(x, half, centre):
    """Exact signed distance [m] of points (n, 3) to an axis-aligned box."""
    q = np.abs(x - centre) - half
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)


def test_contact_gaps_match_a_dense_surface_reference(box_scene, box_grasps):
    from cadgrasp.scenes.surface import sample_geoms
    from cadgrasp.synthesis.contact import ContactModel

    cm = ContactModel(box_scene, "leap")
    box = box_scene.objects[0]
    half = np.array(box.asset.size) * box.scale
    for opening in (0.1, 0.3):
        g = _opened_box_grasp(box_scene, box_grasps, opening)
        gaps = cm.gaps(g)[0]
        cm._place(g.T_table_wrist[0], np.clip(g.q[0], cm.q_lower, cm.q_upper))
        for f, geoms in enumerate(cm.tip_geoms):
            pts, _ = sample_geoms(cm.model, cm.data, geoms, 20000, np.random.default_rng(f))
            ref = _box_distance(pts, half, box.position).min()  # sampled: never below the true distance
            if ref > 0:  # apart: the densest sample is within ~1 mm of the nearest point
                assert gaps[f] - 1e-4 <= ref <= gaps[f] + 1e-3, (opening, f, gaps[f], ref)
            else:  # penetrating: the deepest sample is at most the true depth
                assert gaps[f] <= ref + 1e-4 and gaps[f] < 0


def test_validator_rejects_a_grasp_that_does_not_touch(box_scene, box_grasps):
    from cadgrasp.synthesis.validate import REJECTIONS, GraspValidator, RobustnessConfig, ValidationConfig

    far = _opened_box_grasp(box_scene, box_grasps, 0.3)
    val = GraspValidator(box_scene, "leap", ValidationConfig(robustness=RobustnessConfig(n=0, k=0)))
    v = val.validate(far, np.array([[False, True, True, False]]))  # the index finger is > 2 mm away
    assert v.reason == ["contact_gap"] and "contact_gap" in REJECTIONS and not v.keep[0]
    assert v.contact_gap_m[0, 1] > 0.002 and v.simulated == 0
    # with the thumb active and pressed 3.8 mm into the box (the first test that fails)
    v = val.validate(_opened_box_grasp(box_scene, box_grasps, 0.3, thumb_press_rad=0.2), FINGERS)
    assert v.reason == ["contact_penetration"]


def test_perturbation_draw_is_deterministic_and_bounded(box_scene, box_grasps):
    from cadgrasp.synthesis.validate import GraspValidator, RobustnessConfig, ValidationConfig, perturb_wrists

    cfg = RobustnessConfig(n=200)
    T0 = box_grasps["leap"].T_table_wrist[0]
    Ts = perturb_wrists(T0, 200, np.random.default_rng(5), cfg)
    np.testing.assert_array_equal(Ts, perturb_wrists(T0, 200, np.random.default_rng(5), cfg))
    off = np.linalg.norm(Ts[:, :3, 3] - T0[:3, 3], axis=1)
    assert off.max() <= 0.002 + 1e-12 and off.max() > 0.0015
    R = np.einsum("nji,jk->nik", Ts[:, :3, :3], T0[:3, :3])  # R_i^T R_0: the applied rotation
    ang = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert ang.max() <= 2.0 + 1e-9 and ang.max() > 1.5
    np.testing.assert_allclose(
        Ts[:, :3, :3] @ Ts[:, :3, :3].transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    # the validator's stream is named by (seed, scene, target, "perturb", round, candidate)
    val = GraspValidator(box_scene, "leap", ValidationConfig(robustness=RobustnessConfig(n=4)))
    g = box_grasps["leap"]
    a, b = val.perturbations(g, 0, seed=1, round=0), val.perturbations(g, 0, seed=1, round=0)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, val.perturbations(g, 0, seed=2, round=0))
    assert not np.allclose(a, val.perturbations(g, 0, seed=1, round=1))


@pytest.mark.slow
def test_final_phase_pulls_the_pads_onto_the_surface(box_scene):
    from cadgrasp.synthesis.contact import ContactConfig
    from cadgrasp.synthesis.synthesizer import FinalPhase

    off = ContactConfig(enabled=False)  # the optimizer's own end pose
    base = SynthConfig(iterations=40, contact=off)
    a = GraspSynthesizer("leap", base).synthesize(box_scene, "box", 6, seed=3)
    cfg = SynthConfig(iterations=40, contact=off, final=FinalPhase(iterations=20))
    b = GraspSynthesizer("leap", cfg).synthesize(box_scene, "box", 6, seed=3)
    np.testing.assert_array_equal(a.contact_mask, b.contact_mask)  # same starts, same contacts
    # the pads end nearer the box (sampled distance of the active pads, summed) without going deeper
    assert b.terms["distance"].mean() < 0.7 * a.terms["distance"].mean(), (a.terms["distance"], b.terms["distance"])
    assert b.terms["penetration_max_m"].max() <= max(a.terms["penetration_max_m"].max(), 0.001) + 5e-4
    with pytest.raises(CadGraspError, match="iterations"):
        FinalPhase(iterations=-1)


def test_contact_selection_activates_the_touching_fingers(box_scene, box_grasps):
    from cadgrasp.synthesis.contact import ContactConfig, ContactModel

    g = _opened_box_grasp(box_scene, box_grasps, 0.15)
    cm = ContactModel(box_scene, "leap", ContactConfig(select=True))
    thumb_ring = np.array([[True, False, False, True]])
    q, gaps, active = cm.close_and_select(g, thumb_ring)
    touching = np.abs(cm.finger_gaps(g.T_table_wrist[0], q[0], "box")) <= 0.0015
    # every finger was closed: the index and middle fingers that were not active now touch and are active
    assert active[0, 0] and active[0, 1:].sum() >= 2 and np.array_equal(active[0], touching), (active, gaps)
    assert np.all(np.abs(gaps[0, active[0]]) <= 0.0015) and np.all(np.isnan(gaps[0, ~active[0]]))
    g.q = q
    np.testing.assert_allclose(cm.gaps(g, active), gaps)
    with pytest.raises(CadGraspError, match="select_gap_m"):
        ContactConfig(select_gap_m=0.003)
