import numpy as np
import pytest
import torch

from cadgrasp.kinematics import HandModel
from cadgrasp.sim_eval import EvalConfig, compute_waypoints, move_fingertips
from conftest import HANDS


def _tips(hm, q):
    with torch.no_grad():
        qt = torch.as_tensor(q, dtype=torch.float64)
        return hm.fingertips(hm.forward_kinematics(qt, torch.eye(4, dtype=torch.float64).repeat(len(qt), 1, 1)))


@pytest.mark.parametrize("hand", HANDS)
def test_width_mapper_opens_and_squeezes(hand, box_grasps):
    hm = HandModel(hand, dtype=torch.float64)
    q = box_grasps[hand].q
    p0, n0 = _tips(hm, q)
    q_open = move_fingertips(hm, q, -0.025, parallel_to_palm=False)
    p1, _ = _tips(hm, q_open)
    along = ((p1 - p0) * n0).sum(-1)
    assert torch.all(along < -0.01)  # every fingertip moved outward (limits may cap the full 2.5 cm)
    assert torch.all(along > -0.0251)
    q_sq = move_fingertips(hm, q, 0.03, parallel_to_palm=True)
    p2, _ = _tips(hm, q_sq)
    assert np.all(q_sq >= hm.q_lower.numpy() - 1e-12) and np.all(q_sq <= hm.q_upper.numpy() + 1e-12)
    z_palm = torch.as_tensor(hm.spec.T_root_palm_np[:3, 2])
    n_par = n0 - (n0 @ z_palm).unsqueeze(-1) * z_palm
    # a straight finger whose pad faces along palm -z (the bundled Allegro grasp's idle ring finger) has no
    # direction parallel to the palm to squeeze along; every other fingertip moves inward, parallel to the palm
    squeezes = n_par.norm(dim=-1) > 0.1
    assert squeezes.sum() >= 3
    n_par = n_par / n_par.norm(dim=-1, keepdim=True)
    assert torch.all(((p2 - p0) * n_par).sum(-1)[squeezes] > 0.01)


def test_waypoint_offsets_follow_the_protocol(box_grasps):
    hm = HandModel("leap", dtype=torch.float64)
    g = box_grasps["leap"]
    cfg = EvalConfig()
    wp = compute_waypoints(hm, g.T_table_wrist, g.q, cfg)
    z_palm = g.T_table_wrist[0, :3, :3] @ hm.spec.T_root_palm_np[:3, 2]
    np.testing.assert_allclose(wp.T_pre[0, :3, 3] - g.T_table_wrist[0, :3, 3], 0.10 * z_palm, atol=1e-12)
    # top-down grasp: the approach (palm -z) is along gravity, so the lift retreats along palm +z
    np.testing.assert_allclose(wp.T_lift[0, :3, 3] - g.T_table_wrist[0, :3, 3], 0.20 * z_palm, atol=1e-12)
    # side grasp: palm -z horizontal -> lift straight up
    T_side = g.T_table_wrist.copy()
    Rx = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])
    T_side[0, :3, :3] = Rx @ T_side[0, :3, :3]
    wp2 = compute_waypoints(hm, T_side, g.q, cfg)
    np.testing.assert_allclose(wp2.T_lift[0, :3, 3] - T_side[0, :3, 3], [0, 0, 0.2], atol=1e-12)


def test_fingertip_solve_kinematics_are_made_once_and_match_hand_model():
    from cadgrasp.sim_eval.waypoints import _float64_kinematics

    m = HandModel("leap")  # float32: the solve makes (once) a float64 model and its level-by-level FK
    m64, fk = _float64_kinematics(m)
    assert m64.dtype == torch.float64 and _float64_kinematics(m)[1] is fk
    q = m64.default_q(4) + 0.2 * torch.randn(
        4, m64.spec.num_joints, generator=torch.Generator().manual_seed(0), dtype=torch.float64
    )
    eye = torch.eye(4, dtype=torch.float64).expand(4, 4, 4)
    for a, b in zip(m64.fingertips(fk(q, eye)), m64.fingertips(m64.forward_kinematics(q, eye))):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
