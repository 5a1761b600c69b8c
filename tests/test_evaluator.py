from dataclasses import replace

import numpy as np
import pytest
import torch

from cadgrasp.errors import CadGraspError
from cadgrasp.kinematics import HandModel, sample_hand_point_sets, transform_link_points
from cadgrasp.sim_eval import EvalConfig, Evaluator, compute_waypoints, evaluate_grasps
from cadgrasp.sim_eval.collision import hand_scene_clearance
from cadgrasp.sim_eval.hold import check_hold, hand_parts_touching, object_in_hand
from cadgrasp.sim_eval.waypoints import FingertipMove, solve_fingertip_moves
from cadgrasp.structures import GraspSet, PrimitiveAsset, Scene, SceneObject
from conftest import HANDS


def _shifted(g, dxyz, target="box"):
    T = g.T_table_wrist.copy()
    T[:, :3, 3] += dxyz
    return GraspSet(g.hand, g.joint_names, T, g.q.copy(), None, [target] * len(g))


@pytest.mark.parametrize("hand", HANDS)
@pytest.mark.parametrize("mode", ["protocol", "strict"])
def test_hand_designed_box_grasp_succeeds(box_scene, box_grasps, hand, mode):
    res = evaluate_grasps(box_scene, box_grasps[hand], EvalConfig(mode=mode))
    rec = res.records[0]
    assert rec.success, rec
    assert rec.reason is None and res.mode == mode and rec.mode == mode
    assert rec.lift_height_m["box"] > 0.1  # rose with the hand, not just nudged
    assert rec.contacts_after_squeeze > 0
    assert rec.lifted_objects == ["box"] and rec.target_lifted and rec.held and rec.held_objects == ["box"]
    assert len(rec.hold_parts["box"]) >= 2 and "thumb" in rec.hold_parts["box"]
    assert rec.hold_speed_m_s["box"] < 0.005 and rec.hold_slip_m["box"] < 0.002
    assert rec.open_ok and len(rec.squeeze_along_m) == 4


def test_hand_far_from_every_object_fails(box_scene, box_grasps):
    g = _shifted(box_grasps["leap"], [0.5, 0.5, 0.0])
    for mode in ("protocol", "strict"):
        rec = evaluate_grasps(box_scene, g, EvalConfig(mode=mode)).records[0]
        assert not rec.success and rec.reason == "not_lifted"
        assert rec.contacts_after_squeeze == 0 and abs(rec.lift_height_m["box"]) < 0.005


def test_pregrasp_in_the_table_fails_with_that_reason(box_scene, box_grasps):
    g = _shifted(box_grasps["leap"], [0.5, 0.0, -0.22])  # beside the box, 10 cm backed off still below z = 0
    rec = evaluate_grasps(box_scene, g).records[0]
    assert not rec.success and rec.reason == "pregrasp_collision" and rec.pregrasp_clearance_m < 0


def test_pregrasp_in_the_object_fails_with_that_reason(box_scene, box_grasps):
    g = _shifted(box_grasps["leap"], [0.0, 0.0, -0.12])  # pre-grasp (10 cm back) lands inside the box
    rec = evaluate_grasps(box_scene, g).records[0]
    assert not rec.success and rec.reason == "pregrasp_collision"


def test_same_inputs_same_verdicts_any_thread_count(box_scene, box_grasps):
    g = box_grasps["leap"]
    T = np.concatenate([g.T_table_wrist, _shifted(g, [0.5, 0, 0]).T_table_wrist] * 2)
    many = GraspSet("leap", g.joint_names, T, np.repeat(g.q, 4, 0), None, ["box"] * 4)
    a = evaluate_grasps(box_scene, many, EvalConfig(n_workers=1)).to_dict()
    b = evaluate_grasps(box_scene, many, EvalConfig(n_workers=2)).to_dict()
    for ra, rb in zip(a["records"], b["records"]):
        assert ra["success"] == rb["success"] and ra["reason"] == rb["reason"]
        assert ra["lift_height_m"] == rb["lift_height_m"]  # bitwise: each trial starts from a fresh state
    assert [r["success"] for r in a["records"]] == [True, False, True, False]


def test_strict_mode_needs_the_target_lifted(box_grasps):
    """Two stacked boxes: grasping the top one lifts it; strict mode with the bottom one as target fails."""
    box = PrimitiveAsset("box", (0.025, 0.025, 0.05))
    scene = Scene(
        [
            SceneObject(
                "bottom", PrimitiveAsset("box", (0.06, 0.06, 0.02)), np.array([0, 0, 0.02]), np.array([1.0, 0, 0, 0])
            ),
            SceneObject("box", box, np.array([0, 0, 0.09]), np.array([1.0, 0, 0, 0])),
        ]
    )
    g = _shifted(box_grasps["leap"], [0, 0, 0.04], target="box")
    strict_ok = evaluate_grasps(scene, g, EvalConfig(mode="strict")).records[0]
    assert strict_ok.success, strict_ok
    g_bottom = _shifted(box_grasps["leap"], [0, 0, 0.04], target="bottom")
    wrong = evaluate_grasps(scene, g_bottom, EvalConfig(mode="strict")).records[0]
    assert not wrong.success and wrong.reason == "wrong_object" and wrong.lifted_objects == ["box"]
    protocol = evaluate_grasps(scene, g_bottom, EvalConfig(mode="protocol")).records[0]
    assert protocol.success  # any object counts in protocol mode


def test_unknown_target_and_wrong_hand_are_errors(box_scene, box_grasps):
    with pytest.raises(CadGraspError, match="not an object of scene"):
        evaluate_grasps(box_scene, _shifted(box_grasps["leap"], [0, 0, 0], target="mug"))
    with pytest.raises(CadGraspError, match="evaluator is for"):
        Evaluator(box_scene, "allegro").evaluate(box_grasps["leap"])


def test_object_mass_and_friction_are_explicit(box_scene):
    ev = Evaluator(box_scene, "leap")
    m, w = ev.world.model, ev.world
    assert m.body_mass[w.object_body[0]] == pytest.approx(0.1)
    assert np.all(m.geom_friction[w.hand_geoms, 0] == pytest.approx(0.6))
    assert np.all(m.geom_priority[w.hand_geoms] > m.geom_priority[w.object_geoms[0]].max())
    assert m.geom_friction[w.object_geoms[0][0], 0] == pytest.approx(1.0)


def test_clearance_agrees_with_a_point_sampled_reference(box_scene, box_grasps):
    """mj_geomDistance clearance vs. min box-SDF over dense hand surface samples at the pre-grasp."""
    import mujoco

    hm = HandModel("leap", dtype=torch.float64)
    ps = sample_hand_point_sets(hm)
    ev = Evaluator(box_scene, "leap")
    box = box_scene.objects[0]
    half, c = np.asarray(box.asset.size), box.position
    for dz in (-0.12, -0.09, -0.06):  # penetrating, then approaching
        g = _shifted(box_grasps["leap"], [0, 0, dz])
        wp = compute_waypoints(hm, g.T_table_wrist, g.q, ev.config)
        d = mujoco.MjData(ev.world.model)
        ev._reset(d, wp.T_pre[0], wp.q_pre[0])
        mujoco.mj_kinematics(ev.world.model, d)
        fast = hand_scene_clearance(ev.world, d, distmax=0.05)
        poses = hm.forward_kinematics(torch.tensor(wp.q_pre), torch.tensor(wp.T_pre))
        p = transform_link_points(poses, ps.surface_points, ps.surface_link)[0].numpy()
        q = np.abs(p - c) - half
        sdf = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
        ref = min(sdf.min(), p[:, 2].min())
        # sampled points can only overestimate the exact distance, by about the sample spacing
        assert fast <= ref + 1e-6
        assert ref - fast < 0.004


def test_mesh_objects_are_simulated_per_convex_part(tmp_path, box_grasps):
    from cadgrasp.structures import MeshAsset

    verts = [(x, y, z) for x in (-0.025, 0.025) for y in (-0.025, 0.025) for z in (-0.05, 0.05)]
    lines = [f"v {x} {y} {z}" for x, y, z in verts]
    faces = [
        "f 1 3 2",
        "f 2 3 4",
        "f 5 6 7",
        "f 6 8 7",
        "f 1 2 5",
        "f 2 6 5",
        "f 3 7 4",
        "f 4 7 8",
        "f 1 5 3",
        "f 3 5 7",
        "f 2 4 6",
        "f 4 8 6",
    ]
    (tmp_path / "box.obj").write_text("\n".join(lines + faces) + "\n")
    mesh = MeshAsset((str(tmp_path / "box.obj"),) * 2)  # two coincident parts: two geoms on one body
    scene = Scene([SceneObject("box", mesh, np.array([0, 0, 0.05]), np.array([1.0, 0, 0, 0]))])
    ev = Evaluator(scene, "leap")
    assert len(ev.world.object_geoms[0]) == 2
    assert ev.world.model.body_mass[ev.world.object_body[0]] == pytest.approx(0.1)
    assert ev.evaluate(box_grasps["leap"]).records[0].success


def test_an_unstable_simulation_is_reported_as_such(box_scene, box_grasps):
    # a 100 ms physics step cannot hold the stiff contacts: MuJoCo diverges and resets
    rec = evaluate_grasps(box_scene, box_grasps["leap"], EvalConfig(control_hz=10.0, substeps=1)).records[0]
    assert not rec.success and rec.reason == "unstable"


def _two_boxes():
    """The bundled box plus a second one 30 cm away (out of the hand's reach)."""
    box = PrimitiveAsset("box", (0.025, 0.025, 0.05))
    return Scene(
        [
            SceneObject("box", box, np.array([0, 0, 0.05]), np.array([1.0, 0, 0, 0])),
            SceneObject("other", box, np.array([0.3, 0, 0.05]), np.array([1.0, 0, 0, 0])),
        ]
    )


def test_lifting_another_object_than_the_target(box_grasps):
    """The grasp lifts 'box' but names 'other' as its target: protocol success, strict wrong_object."""
    g = _shifted(box_grasps["leap"], [0, 0, 0], target="other")
    p = evaluate_grasps(_two_boxes(), g, EvalConfig(mode="protocol")).records[0]
    assert p.success and p.reason is None  # the official rule: any object
    assert p.lifted_objects == ["box"] and not p.target_lifted and p.held_objects == ["box"]
    assert not p.held  # the target is named, and it is not the one held
    s = evaluate_grasps(_two_boxes(), g, EvalConfig(mode="strict")).records[0]
    assert not s.success and s.reason == "wrong_object" and not s.target_lifted and not s.held
    # without a target, protocol mode infers the nearest object and counts any held object
    g_none = GraspSet("leap", g.joint_names, g.T_table_wrist, g.q, None, None)
    n = evaluate_grasps(_two_boxes(), g_none).records[0]
    assert n.target == "box" and n.target_inferred and n.held and n.target_lifted


def test_an_airborne_object_is_not_held(box_scene):
    """A state built by hand: the box flung upwards, 15 cm up, the hand 30 cm away."""
    import mujoco

    ev = Evaluator(box_scene, "leap")
    w, m = ev.world, ev.world.model
    d = mujoco.MjData(m)
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.0, 0.3]
    ev._reset(d, T, np.asarray(ev.spec.default_open_q))
    a = w.object_qpos_adr[0]
    d.qpos[a + 2] = 0.05 + 0.15
    mujoco.mj_forward(m, d)
    start = object_in_hand(w, d, 0)
    d.qvel[w.object_dof_adr[0] + 2] = 1.0  # 1 m/s upwards: knocked up
    mujoco.mj_forward(m, d)
    c = check_hold(w, d, 0, start, float(ev.object_z0[0]))
    assert c.parts == () and c.speed_m_s == pytest.approx(1.0, rel=1e-6) and c.rise_m == pytest.approx(0.15)
    assert not c.held(ev.config) and not c.fell(ev.config)  # up, but nothing holds it
    # the same box at rest there would still lack the hand contacts
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    c = check_hold(w, d, 0, start, float(ev.object_z0[0]))
    assert c.speed_m_s < 1e-9 and not c.held(ev.config)
    # and the measured parts come from real contacts: the grasp state after the squeeze has them
    assert hand_parts_touching(w, d, 0) == ()


def test_an_object_that_falls_during_the_hold_slipped(box_scene, box_grasps):
    """The bundled grasp on a 0.27 kg box with the stiff wrist (the jerk at the start of the lift loosens it): still
    15 cm up when the lift ends, out of the hand after the hold. Protocol keeps the official verdict (lifted =
    success) and reports it is not held."""
    heavy = {"object_mass": 0.27, "wrist_stiffness_n_m": None}
    p = evaluate_grasps(box_scene, box_grasps["leap"], EvalConfig(**heavy)).records[0]
    assert p.success and p.target_lifted and p.lift_height_m["box"] > 0.1
    assert not p.held and p.hold_slip_m["box"] > 0.05 and p.hold_parts["box"] == []
    s = evaluate_grasps(box_scene, box_grasps["leap"], EvalConfig(mode="strict", **heavy)).records[0]
    assert not s.success and s.reason == "slipped" and s.target_lifted and not s.held


def test_the_pd_driven_wrist_lifts_smoothly_and_holds_what_the_stiff_one_shakes_loose(box_scene, box_grasps):
    """The wrist follows a carriage of the hand's mass on the original's drive (800 N/m, 20 N s/m): it starts the
    lift over tens of milliseconds instead of jumping to 0.2 m/s, and the bundled grasp holds a 0.27 kg box that the
    stiff wrist (``wrist_stiffness_n_m`` None) loses in the hold."""
    heavy = EvalConfig(mode="strict", object_mass=0.27)
    assert heavy.wrist_stiffness_n_m == 800.0 and heavy.wrist_damping_n_s_m == 20.0
    pd = evaluate_grasps(box_scene, box_grasps["leap"], heavy).records[0]
    stiff = evaluate_grasps(box_scene, box_grasps["leap"], replace(heavy, wrist_stiffness_n_m=None)).records[0]
    assert pd.success and pd.held and not stiff.success and stiff.reason == "slipped"
    # the wrist itself: the carriage trails the lift by a few millimetres and settles within the hold
    ev = Evaluator(box_scene, "leap", EvalConfig())
    assert 0.5 < ev.world.hand_mass_kg < 1.0  # LEAP: 0.75 kg
    T = box_grasps["leap"].T_table_wrist[0]
    carriage = ev._carriage(T)
    goal = T[:3, 3].copy()
    lag, speed = [], []
    for _ in range(60):  # the lift's 60 control steps, 0.2 m in 1 s, 8 physics steps each
        goal = goal + [0, 0, 0.2 / 60]
        lag.append(goal[2] - [carriage.step(goal) for _ in range(8)][-1][2])
        speed.append(carriage.v[2])
    assert 0.003 < lag[-1] < 0.008  # a ramp's steady lag v c / k = 5 mm
    assert speed[0] < 0.1 and 0.15 < speed[5] < 0.3  # from rest to the lift's 0.2 m/s over ~0.1 s
    for _ in range(30 * 8):  # the hold
        x = carriage.step(goal)
    assert abs(x[2] - goal[2]) < 1e-3


def test_the_wrist_carriage_matches_the_damped_oscillator():
    """Exact per-step integration against the closed-form step response of m x'' = -k (x - 1) - c x'."""
    from cadgrasp.sim_eval.wrist import WristCarriage

    m, k, c, dt = 0.746, 800.0, 20.0, 1 / 480
    w = WristCarriage(np.zeros(3), m, k, c, dt)
    x = np.array([w.step(np.array([1.0, 0.0, 0.0]))[0] for _ in range(300)])
    t = dt * np.arange(1, 301)
    om, z = np.sqrt(k / m), c / (2 * np.sqrt(k * m))
    od = om * np.sqrt(1 - z * z)
    ref = 1 - np.exp(-z * om * t) * (np.cos(od * t) + z * om / od * np.sin(od * t))
    np.testing.assert_allclose(x, ref, atol=1e-12)
    with pytest.raises(CadGraspError, match="stiffness > 0"):
        WristCarriage(np.zeros(3), m, 0.0, c, dt)
    with pytest.raises(CadGraspError, match="wrist_stiffness_n_m"):
        EvalConfig(wrist_stiffness_n_m=-1.0)


def test_without_a_hold_the_held_check_runs_at_the_end_of_the_lift(box_scene, box_grasps):
    """hold_s = 0 checks the state the lift ends in: nothing could slip yet. With the stiff wrist, which stops
    dead, the box still lags the hand by centimetres per second then (why the default holds 0.5 s before judging);
    the PD-driven wrist slows down smoothly, so there it is already nearly at rest."""
    for stiff in (None, 800.0):
        cfg = EvalConfig(wrist_stiffness_n_m=stiff)
        rec = evaluate_grasps(box_scene, box_grasps["leap"], replace(cfg, hold_s=0.0)).records[0]
        held = evaluate_grasps(box_scene, box_grasps["leap"], cfg).records[0]
        assert rec.success and rec.hold_slip_m["box"] == 0.0 and len(rec.hold_parts["box"]) >= 2
        assert held.hold_speed_m_s["box"] < 0.001
        if stiff is None:
            assert rec.hold_speed_m_s["box"] > 10 * held.hold_speed_m_s["box"]
        else:
            assert rec.hold_speed_m_s["box"] < 0.02


def test_the_fingertip_check_flags_a_finger_moving_the_wrong_way():
    """LEAP at its lower joint limits (fingers hyper-extended) asked to open 2.5 cm: the clamped
    solve moves the fingertips inward, against the request, and the check says so."""
    hm = HandModel("leap", dtype=torch.float64)
    q = hm.q_lower.numpy()[None]
    q_open, move = solve_fingertip_moves(hm, q, -0.025, parallel_to_palm=False)
    assert np.all(move.ratio[0] < 0) and np.all(move.along_m[0] < 0)  # every tip went the wrong way
    assert not np.any(move.ok(0.5, 1.5))
    # the achieved displacement agrees with forward kinematics of the returned joints
    eye = torch.eye(4, dtype=torch.float64)[None]
    p0 = hm.fingertips(hm.forward_kinematics(torch.as_tensor(q), eye))[0]
    p1 = hm.fingertips(hm.forward_kinematics(torch.as_tensor(q_open), eye))[0]
    np.testing.assert_allclose(move.achieved_m, (p1 - p0).numpy(), atol=1e-12)
    # the same solve from the open pre-shape is fine: every tip moves 2.5 cm outward
    _, ok_move = solve_fingertip_moves(hm, np.array([hm.spec.default_open_q]), -0.025, parallel_to_palm=False)
    assert np.all(ok_move.ok(0.5, 1.5)) and np.allclose(ok_move.along_m, 0.025, atol=1e-4)
    # a request reversed for one finger only flags that finger
    req = ok_move.requested_m.copy()
    req[0, 1] *= -1
    assert FingertipMove(req, ok_move.achieved_m).ok(0.5, 1.5).tolist() == [[True, False, True, True]]
    # overshoot: twice the request
    assert not np.any(FingertipMove(ok_move.requested_m, 2 * ok_move.achieved_m).ok(0.5, 1.5))


def test_the_squeeze_check_is_reported_per_grasp(box_scene, box_grasps):
    """The bundled LEAP grasp: the thumb's squeeze target moves only 13 mm of the 30 mm asked
    (its pad normal points mostly along palm z, which the squeeze removes); reported, verdict unchanged."""
    rec = evaluate_grasps(box_scene, box_grasps["leap"]).records[0]
    assert rec.success and not rec.squeeze_ok
    assert rec.squeeze_along_m[0] < 0.015 and all(abs(a - 0.03) < 1e-4 for a in rec.squeeze_along_m[1:])
    assert rec.squeeze_error_m[0] > 0.01


def test_hold_settings_are_validated():
    from cadgrasp.errors import ConfigError

    with pytest.raises(ConfigError, match="hold_s"):
        EvalConfig(hold_s=-1.0)
    with pytest.raises(ConfigError, match="fingertip_ratio"):
        EvalConfig(fingertip_ratio_min=1.2)
    assert EvalConfig().steps_hold == 30


def test_an_empty_grasp_set_gives_an_empty_result(box_scene, box_grasps):
    res = evaluate_grasps(box_scene, box_grasps["leap"].subset(np.zeros(0, np.int64)), EvalConfig(mode="strict"))
    assert res.n == 0 and res.records == [] and res.success_rate == 0.0 and res.mode == "strict"


def test_per_row_fingertip_requests_solve_each_row_as_alone():
    """``compute_waypoints`` solves opening and squeeze in one batch: each row's answer is the one it gets alone."""
    hm = HandModel("leap", dtype=torch.float64)
    rng = np.random.default_rng(5)
    lo, hi = hm.q_lower.numpy(), hm.q_upper.numpy()
    q = lo + rng.uniform(0.3, 0.7, size=(3, len(lo))) * (hi - lo)
    q_open, m_open = solve_fingertip_moves(hm, q, -0.025, parallel_to_palm=False)
    q_sq, m_sq = solve_fingertip_moves(hm, q, 0.03, parallel_to_palm=True)
    delta = np.r_[np.full(3, -0.025), np.full(3, 0.03)]
    q_both, m_both = solve_fingertip_moves(hm, np.r_[q, q], delta, np.r_[np.zeros(3, bool), np.ones(3, bool)])
    np.testing.assert_allclose(q_both, np.r_[q_open, q_sq], rtol=0, atol=1e-12)
    np.testing.assert_allclose(m_both.requested_m, np.r_[m_open.requested_m, m_sq.requested_m], rtol=0, atol=1e-12)
    np.testing.assert_allclose(m_both.achieved_m, np.r_[m_open.achieved_m, m_sq.achieved_m], rtol=0, atol=1e-12)
    wp = compute_waypoints(hm, np.repeat(np.eye(4)[None], 3, 0), q, EvalConfig())
    np.testing.assert_allclose(wp.q_pre, q_open, rtol=0, atol=1e-12)
    np.testing.assert_allclose(wp.q_squeeze, q_sq, rtol=0, atol=1e-12)
