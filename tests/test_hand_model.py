import mujoco
import numpy as np
import pytest
import torch

from cadgrasp.geometry import make_transform, quat_to_matrix
from cadgrasp.kinematics import HandModel
from cadgrasp.sim_eval.hand_check import fk_max_error
from conftest import DEVICE, HANDS


@pytest.mark.parametrize("hand", HANDS)
def test_fk_matches_mujoco_float64(hand):
    pos_err, rot_err = fk_max_error(hand, n=64, seed=1)
    assert pos_err < 1e-5 and rot_err < 1e-6


@pytest.mark.parametrize("hand", HANDS)
def test_fk_float32_matches_mujoco(hand):
    hm32 = HandModel(hand, device=DEVICE, dtype=torch.float32)
    m = hm32.mj_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    q = rng.uniform(hm32.q_lower.cpu().numpy(), hm32.q_upper.cpu().numpy())
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    pos = np.array([0.1, -0.2, 0.3])
    d.qpos[:3], d.qpos[3:7] = pos, quat
    d.qpos[[m.jnt_qposadr[m.joint(n).id] for n in hm32.spec.joint_names]] = q
    mujoco.mj_kinematics(m, d)
    T = torch.tensor(make_transform(quat_to_matrix(quat), pos), dtype=torch.float32, device=DEVICE)[None]
    P = hm32.forward_kinematics(torch.tensor(q, dtype=torch.float32, device=DEVICE)[None], T)[0].cpu().numpy()
    err = np.abs(P[:, :3, 3] - d.xpos[[lk.body_id for lk in hm32.links]]).max()
    assert err < 1e-5


@pytest.mark.parametrize("hand", HANDS)
def test_fk_gradients_match_finite_differences(hand):
    hm = HandModel(hand, dtype=torch.float64)
    rng = np.random.default_rng(4)
    q = torch.tensor(rng.uniform(hm.q_lower.numpy(), hm.q_upper.numpy(), (2, hm.spec.num_joints)), requires_grad=True)
    T = torch.tensor(
        np.stack([make_transform(quat_to_matrix(rng.normal(size=4)), rng.normal(size=3) * 0.1) for _ in range(2)]),
        requires_grad=True,
    )
    tips_of = lambda q_, T_: hm.fingertips(hm.forward_kinematics(q_, T_))[0]  # noqa: E731
    assert torch.autograd.gradcheck(tips_of, (q, T), eps=1e-6, atol=1e-6)


def test_batch_is_independent_and_shapes():
    hm = HandModel("leap", dtype=torch.float64)
    q = hm.default_q(3)
    q[1] += 0.3
    T = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    P = hm.forward_kinematics(q, T)
    assert P.shape == (3, len(hm.links), 4, 4)
    P0 = hm.forward_kinematics(q[:1], T[:1])
    torch.testing.assert_close(P[0], P0[0])
    with pytest.raises(Exception, match="shape"):
        hm.forward_kinematics(q[:, :5], T)


@pytest.mark.parametrize("hand", HANDS)
def test_palm_convention(hand):
    """Palm frame: fingers along +x, thumb towards +y, flexing moves fingertips to the palm -z side."""
    hm = HandModel(hand, dtype=torch.float64)
    T_palm = torch.eye(4, dtype=torch.float64)[None]
    T_root = hm.root_from_palm(T_palm)
    q_open = torch.zeros(1, hm.spec.num_joints, dtype=torch.float64).clamp(hm.q_lower, hm.q_upper)
    tips, normals = hm.fingertips(hm.forward_kinematics(q_open, T_root))
    fingers = tips[0, 1:]
    assert torch.all(fingers[:, 0] > 0.04)  # fingers extend along palm +x beyond the palm centre
    assert tips[0, 0, 1] > fingers[:, 1].max()  # thumb on the +y side
    flexed = q_open.clone()
    for f in ("mcp", "pip", "dip") if hand == "leap" else ("j1", "j2", "j3"):
        for i, n in enumerate(hm.spec.joint_names):
            if n.endswith(f) and not n.startswith("th"):
                flexed[0, i] = 0.8
    tips_f, _ = hm.fingertips(hm.forward_kinematics(flexed, T_root))
    assert torch.all(tips_f[0, 1:, 2] < fingers[:, 2] - 0.02)  # curled towards the grasping side (-z)


@pytest.mark.parametrize("hand", HANDS)
def test_fingertip_normals_point_where_the_pad_moves(hand):
    hm = HandModel(hand, dtype=torch.float64)
    q = hm.default_q().clamp(hm.q_lower, hm.q_upper)
    T = torch.eye(4, dtype=torch.float64)[None]
    p0, n0 = hm.fingertips(hm.forward_kinematics(q, T))
    assert torch.allclose(n0.norm(dim=-1), torch.ones(1, len(hm.spec.fingertips), dtype=torch.float64))
    for k, chain in enumerate(hm.spec.finger_chains):
        last = [hm.links[hm.link_index(b)].q_index for b in chain if hm.links[hm.link_index(b)].q_index >= 0][-1]
        q2 = q.clone()
        q2[0, last] += 1e-3
        p1, _ = hm.fingertips(hm.forward_kinematics(q2, T))
        move = p1[0, k] - p0[0, k]
        # the pad sits near the last joint, so its motion tilts up to ~35 deg from the pad normal
        assert torch.dot(move / move.norm(), n0[0, k]) > 0.8


@pytest.mark.gpu
def test_fk_on_cuda_matches_cpu():
    cpu = HandModel("leap", dtype=torch.float32)
    gpu = HandModel("leap", device="cuda", dtype=torch.float32)
    q, T = cpu.default_q(4), torch.eye(4).repeat(4, 1, 1)
    torch.testing.assert_close(gpu.forward_kinematics(q.cuda(), T.cuda()).cpu(), cpu.forward_kinematics(q, T))
