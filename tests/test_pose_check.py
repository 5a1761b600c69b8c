"""The judge checks the grasp it is given: penetration and self-collision at the commanded grasp pose.

Adversarial copies of a good grasp must fail in strict mode with the reason that names what is wrong; the
fast MuJoCo measure must agree with a slow, obvious reference; the cover must contain the visual meshes.
"""

from dataclasses import replace

import mujoco
import numpy as np
import pytest
import torch
from scipy.spatial import ConvexHull

from cadgrasp.geometry.rotations import quat_to_matrix
from cadgrasp.kinematics import HandModel
from cadgrasp.kinematics.cover import COVER_PREFIX, cover_pieces
from cadgrasp.kinematics.mjcf import load_hand_spec
from cadgrasp.kinematics.registry import get_hand
from cadgrasp.kinematics.self_contact import link_polytopes, max_self_penetration, self_penetration_energy_exact
from cadgrasp.sim_eval import EvalConfig, Evaluator, evaluate_grasps, legacy_rules
from cadgrasp.structures import GraspSet
from conftest import HANDS


def _moved(g: GraspSet, T: np.ndarray | None = None, q: np.ndarray | None = None) -> GraspSet:
    T = g.T_table_wrist.copy() if T is None else T[None]
    q = g.q.copy() if q is None else q[None]
    return GraspSet(g.hand, g.joint_names, T, q, None, ["box"])


def _pushed(g: GraspSet, hand: str, depth_m: float) -> GraspSet:
    """The grasp with its wrist moved ``depth_m`` into the box: horizontally, from the index fingertip's pad
    towards the box's axis (the top grasp's palm is 6 cm above the box, so along the approach axis the pads
    would only slide down the faces)."""
    hm = HandModel(hand, dtype=torch.float64)
    tips, _ = hm.fingertips(hm.forward_kinematics(torch.tensor(g.q[:1]), torch.tensor(g.T_table_wrist[:1])))
    towards = -tips[0, 1].numpy().copy()  # the box stands at the table origin
    towards[2] = 0.0
    out = g.T_table_wrist[0].copy()
    out[:3, 3] += towards / np.linalg.norm(towards) * depth_m
    return _moved(g, T=out)


def _crossed(g: GraspSet) -> GraspSet:
    """LEAP's index abducted towards the ring finger and the ring finger towards the index, 10 cm above the box
    (so nothing but the fingers touch)."""
    q = g.q[0].copy()
    names = list(g.joint_names)
    q[names.index("if_rot")], q[names.index("rf_rot")] = 1.047, -1.047
    q[names.index("if_mcp")] = q[names.index("rf_mcp")] = 1.2
    T = g.T_table_wrist[0].copy()
    T[2, 3] += 0.10
    return _moved(g, T=T, q=q)


@pytest.mark.parametrize("hand", HANDS)
def test_the_bundled_grasps_pass_both_rules(box_scene, box_grasps, hand):
    for mode in ("protocol", "strict"):
        rec = evaluate_grasps(box_scene, box_grasps[hand], EvalConfig(mode=mode)).records[0]
        assert rec.success, rec
        assert rec.grasp_penetration_m <= 0.001 and rec.self_penetration_m <= 0.001


@pytest.mark.slow
def test_adversarial_grasps_fail_in_strict_mode_with_their_reason(box_scene, box_grasps):
    g = box_grasps["leap"]
    open_q = np.array(get_hand("leap").default_open_q)
    under = g.T_table_wrist[0].copy()
    under[2, 3] = 0.01  # the palm at the table's height: the hand is in the table
    far = g.T_table_wrist[0].copy()
    far[:3, 3] += [0.05, 0.0, 0.0]
    cases = {
        "pushed 1 cm": (_pushed(g, "leap", 0.01), {"grasp_penetration"}),
        "pushed 2 cm": (_pushed(g, "leap", 0.02), {"grasp_penetration"}),
        "fingers crossed": (_crossed(g), {"self_collision"}),
        "5 cm away": (_moved(g, T=far), {"grasp_penetration", "not_lifted", "dropped", "slipped", "not_held"}),
        "fully open": (_moved(g, q=open_q), {"not_lifted", "dropped", "slipped", "not_held"}),
        "under the table": (_moved(g, T=under), {"grasp_penetration"}),
    }
    strict, protocol = Evaluator(box_scene, "leap", EvalConfig(mode="strict")), Evaluator(box_scene, "leap")
    for name, (grasp, reasons) in cases.items():
        rec = strict.evaluate(grasp).records[0]
        assert not rec.success and rec.reason in reasons, (name, rec.reason)
        p = protocol.evaluate(grasp).records[0]  # protocol mode reports both numbers and keeps the official rule
        assert p.grasp_penetration_m == pytest.approx(rec.grasp_penetration_m)
        assert p.self_penetration_m == pytest.approx(rec.self_penetration_m)
        assert p.reason not in ("grasp_penetration", "self_collision")
    assert strict.evaluate(cases["under the table"][0]).records[0].grasp_penetration_with == "table"
    crossed = strict.evaluate(cases["fingers crossed"][0]).records[0]
    assert crossed.self_penetration_m > 0.005 and {"if", "rf"} <= {n[:2] for n in crossed.self_penetration_links}


def test_the_rule_before_lets_a_pushed_grasp_through(box_scene, box_grasps):
    """What the check changes: the same grasp pushed 2 cm into the box, judged by the rule before and now."""
    g = _pushed(box_grasps["leap"], "leap", 0.02)
    now = evaluate_grasps(box_scene, g, EvalConfig(mode="strict")).records[0]
    before = evaluate_grasps(box_scene, g, legacy_rules(EvalConfig(mode="strict"))).records[0]
    assert now.reason == "grasp_penetration"
    assert before.reason != "grasp_penetration" and before.grasp_penetration_m == now.grasp_penetration_m


def test_fingers_collide_in_strict_simulation_only(box_scene):
    ev = {m: Evaluator(box_scene, "leap", EvalConfig(mode=m)) for m in ("protocol", "strict")}
    old = Evaluator(box_scene, "leap", legacy_rules(EvalConfig(mode="strict")))

    def hand_hand(e):
        m, g = e.world.model, e.world.hand_geoms
        return int(np.sum((m.geom_contype[g][:, None] & m.geom_conaffinity[g][None]) != 0))

    assert hand_hand(ev["protocol"]) == 0 and hand_hand(old) == 0 and hand_hand(ev["strict"]) > 0
    m = ev["strict"].world.model
    body = {m.body(b).name: b for b in range(m.nbody)}
    excluded = set()
    for sig in m.exclude_signature:  # MuJoCo's (body1 << 16) + body2
        excluded |= {(int(sig >> 16), int(sig & 0xFFFF)), (int(sig & 0xFFFF), int(sig >> 16))}
    # the same finger and the palm are excluded, different fingers are not
    assert (body["hand/if_px"], body["hand/if_ds"]) in excluded and (body["hand/palm"], body["hand/if_md"]) in excluded
    assert (body["hand/if_ds"], body["hand/mf_ds"]) not in excluded


def _minkowski_depth(a: np.ndarray, b: np.ndarray) -> float:
    """Penetration depth [m] of two convex point hulls a (V, 3) and b (W, 3), the slow, obvious way: the
    distance from the origin to the boundary of their Minkowski difference when it contains the origin (0
    when it does not)."""
    diff = (a[:, None] - b[None]).reshape(-1, 3)
    eq = ConvexHull(diff).equations  # n . x + d <= 0 inside
    return float(max(0.0, -eq[:, 3].max()))


def _world_points(ev: Evaluator, d: mujoco.MjData, g: int) -> np.ndarray:
    """The points whose hull is geom g (a box: corners; a mesh: its vertices) in the world frame."""
    m = ev.world.model
    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
        local = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * m.geom_size[g]
    else:
        mid = m.geom_dataid[g]
        local = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]].astype(float)
    return local @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]


@pytest.mark.slow
@pytest.mark.parametrize("hand", HANDS)
def test_the_fast_measure_agrees_with_a_minkowski_reference(box_scene, box_grasps, hand):
    """Every penetration the pose check reports equals, within 0.5 mm, the exact depth of the same two convex
    pieces computed from their Minkowski difference (scene and self-collision pairs alike)."""
    ev = Evaluator(box_scene, hand, EvalConfig(mode="strict"))
    g = box_grasps[hand]
    poses = [_pushed(g, hand, 0.01), _pushed(g, hand, 0.02)] + ([_crossed(g)] if hand == "leap" else [])
    m, w = ev.world.model, ev.world
    checked = 0
    for grasp in poses:
        pc = ev.check_pose(grasp.T_table_wrist[0], grasp.q[0])
        d = ev._data()  # check_pose left this grasp's configuration here
        best_obj = max(
            (
                _minkowski_depth(_world_points(ev, d, a), _world_points(ev, d, b))
                for a, b in w.object_pairs
                if np.linalg.norm(d.geom_xpos[a] - d.geom_xpos[b]) < m.geom_rbound[a] + m.geom_rbound[b]
            ),
            default=0.0,
        )
        best_self = max(
            (
                _minkowski_depth(_world_points(ev, d, a), _world_points(ev, d, b))
                for a, b in w.self_pairs
                if np.linalg.norm(d.geom_xpos[a] - d.geom_xpos[b]) < m.geom_rbound[a] + m.geom_rbound[b]
            ),
            default=0.0,
        )
        assert pc.penetration_m == pytest.approx(best_obj, abs=5e-4)
        assert pc.self_penetration_m == pytest.approx(best_self, abs=5e-4)
        checked += (best_obj > 0) + (best_self > 0)
    assert checked >= 2  # the references measured real penetrations, not zeros


@pytest.mark.parametrize("hand", HANDS)
def test_the_cover_contains_every_visual_vertex_and_the_collision_geoms(hand):
    spec = get_hand(hand)
    m = load_hand_spec(spec, keep_visual=True).compile()
    pieces = cover_pieces(spec)
    hulls = {}
    for p in pieces:
        hulls.setdefault(p.body, []).append(ConvexHull(p.points()).equations)
    visual = (m.geom_contype == 0) & (m.geom_conaffinity == 0)
    n_checked = 0
    for g in np.flatnonzero(visual & (m.geom_type == mujoco.mjtGeom.mjGEOM_MESH)):
        body = m.body(m.geom_bodyid[g]).name
        mid = m.geom_dataid[g]
        v = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]].astype(float)
        p = v @ quat_to_matrix(m.geom_quat[g]).T + m.geom_pos[g]
        inside = np.zeros(len(p), bool)
        for eq in hulls[body]:
            inside |= (p @ eq[:, :3].T + eq[:, 3]).max(1) <= 1e-6
        assert inside.all(), (body, int((~inside).sum()))
        n_checked += len(p)
    assert n_checked > 1000
    grown = max(p.grown_m for p in pieces)
    assert grown > 0.001  # the collision geometry alone does not cover these hands (what the cover is for)


@pytest.mark.parametrize("hand", HANDS)
def test_the_cover_geoms_do_not_change_the_simulation(box_scene, hand):
    ev = Evaluator(box_scene, hand)
    m = ev.world.model
    cover = [g for g in range(m.ngeom) if m.geom(g).name.startswith("hand/" + COVER_PREFIX)]
    assert len(cover) == len(cover_pieces(get_hand(hand)))
    assert np.all(m.geom_contype[cover] == 0) and np.all(m.geom_conaffinity[cover] == 0)
    assert not set(cover) & set(ev.world.hand_geoms.tolist())


@pytest.mark.parametrize("hand", HANDS)
def test_the_hand_clears_itself_at_its_rest_poses(box_scene, hand):
    """Neither the joints' zero pose (clamped to the limits) nor the open pre-shape counts as self-collision."""
    ev = Evaluator(box_scene, hand)
    T = np.eye(4)
    T[2, 3] = 0.5
    for q in (np.zeros(ev.spec.num_joints), np.array(ev.spec.default_open_q)):
        assert ev.check_pose(T, q).self_penetration_m <= 0.001


def test_the_self_penetration_energy_sees_crossed_fingers_and_has_true_gradients(box_grasps):
    hm = HandModel("leap", dtype=torch.float64)
    polys = link_polytopes(hm)
    g = _crossed(box_grasps["leap"])
    q = torch.tensor(g.q, requires_grad=True)
    T = torch.tensor(g.T_table_wrist)
    e = self_penetration_energy_exact(hm.forward_kinematics(q, T), polys)
    assert e.item() > 0 and max_self_penetration(hm.forward_kinematics(q, T), polys).item() > 0.005
    (grad,) = torch.autograd.grad(e.sum(), q)
    k = list(g.joint_names).index("if_rot")
    h = 1e-6
    qp, qm = q.detach().clone(), q.detach().clone()
    qp[0, k] += h
    qm[0, k] -= h
    fd = (
        self_penetration_energy_exact(hm.forward_kinematics(qp, T), polys)
        - self_penetration_energy_exact(hm.forward_kinematics(qm, T), polys)
    ) / (2 * h)
    assert grad[0, k].item() == pytest.approx(fd.item(), rel=1e-3, abs=1e-6)
    open_q = hm.default_q()
    assert self_penetration_energy_exact(hm.forward_kinematics(open_q, T), polys).item() == 0.0


def test_pose_limits_are_validated():
    for bad in (-0.001, float("nan")):
        with pytest.raises(Exception, match="grasp_penetration_max_m"):
            EvalConfig(grasp_penetration_max_m=bad)
    assert replace(EvalConfig(), self_penetration_max_m=None).self_penetration_max_m is None


def test_points_moved_onto_the_cover_lie_on_its_surface():
    """``onto_cover`` (stage 2's ``cover_contacts``): collision-surface points go along their normals to their link's
    cover, never farther than the link's cover grew, and stay where the cover is the collision geometry."""
    from cadgrasp.kinematics.point_sets import sample_hand_point_sets
    from cadgrasp.kinematics.self_contact import cover_growth, onto_cover

    hand = HandModel(get_hand("leap"), dtype=torch.float64)
    ps = sample_hand_point_sets(hand)
    polys = link_polytopes(hand, exact=True)
    grown = cover_growth(hand)
    moved = onto_cover(ps.surface_points, ps.surface_normals, ps.surface_link, polys, grown)
    step = (moved - ps.surface_points).norm(dim=1)
    assert (step <= grown[ps.surface_link] + 1e-9).all()
    assert 0.0 < float(grown.max()) < 0.011  # LEAP's cover grows up to ~10 mm (the palm)
    # a moved point is on its link's cover: inside or on every plane of some piece of the link, on one of them
    pl = polys.planes
    for i in torch.nonzero(step > 1e-4).flatten()[:200]:
        pieces = torch.nonzero(polys.link == ps.surface_link[i]).flatten()
        side = pl[pieces, :, :3] @ moved[i] + pl[pieces, :, 3]  # (P, F)
        on_some = ((side <= 1e-6).all(1) & (side.max(1).values > -1e-6)).any()
        capped = step[i] >= grown[ps.surface_link[i]] - 1e-9
        assert bool(on_some) or bool(capped)
    # on a link the cover did not grow, nothing moves
    flat = grown[ps.surface_link] == 0
    if flat.any():
        assert step[flat].max() < 1e-12
