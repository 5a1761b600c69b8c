import dataclasses

import mujoco
import numpy as np
import pytest

from cadgrasp.errors import CadGraspError, UnknownNameError
from cadgrasp.kinematics import HandModel, get_hand, list_hands, load_hand_model, register_hand
from cadgrasp.sim_eval.hand_check import check_hand
from conftest import HANDS


def test_builtin_hands_registered():
    assert set(HANDS) <= set(list_hands())


def test_unknown_hand_lists_available():
    with pytest.raises(UnknownNameError, match="available: .*leap"):
        get_hand("shadow")


@pytest.mark.parametrize("hand", HANDS)
def test_joint_order_matches_mjcf_and_limits_come_from_it(hand):
    spec = get_hand(hand)
    m = load_hand_model(spec)
    hinges = [m.joint(j).name for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    assert list(spec.joint_names) == hinges  # one order: the MJCF's depth-first order
    hm = HandModel(hand)
    for i, name in enumerate(spec.joint_names):
        lo, hi = m.jnt_range[m.joint(name).id]
        assert hm.q_lower[i].item() == pytest.approx(lo) and hm.q_upper[i].item() == pytest.approx(hi)
    q0 = np.asarray(spec.default_open_q)
    assert np.all(q0 >= hm.q_lower.numpy() - 1e-9) and np.all(q0 <= hm.q_upper.numpy() + 1e-9)
    groups = spec.thumb_links + spec.finger_links + spec.palm_links
    assert len(set(groups)) == len(groups)
    assert set(groups) == set(hm.link_names)  # every link belongs to exactly one group


def test_leap_limits_are_the_known_ones():
    hm = HandModel("leap")
    lim = dict(zip(hm.spec.joint_names, zip(hm.q_lower.tolist(), hm.q_upper.tolist())))
    assert lim["if_mcp"] == pytest.approx((-0.314, 2.23))
    assert lim["if_rot"] == pytest.approx((-1.047, 1.047))
    assert lim["th_ipl"] == pytest.approx((-1.34, 1.88))


@pytest.mark.parametrize("hand", HANDS)
def test_hands_check_passes(hand):
    rep = check_hand(hand, sim_seconds=1.0, fk_samples=16)
    assert rep["ok"], rep["problems"]
    assert rep["fk_max_error_m"] < 1e-5
    assert rep["sim_warnings"] == {}
    assert rep["licence_file"]


def test_q_dict_conversion_errors():
    spec = get_hand("leap")
    q = spec.q_from_dict(dict.fromkeys(spec.joint_names, 0.1))
    assert q.shape == (16,)
    with pytest.raises(UnknownNameError, match="if_mcp"):
        spec.q_from_dict({"j0": 0.0})
    with pytest.raises(CadGraspError, match="missing joints"):
        spec.q_from_dict({"if_mcp": 0.0})


def test_spec_validation():
    spec = get_hand("leap")
    with pytest.raises(CadGraspError, match="one per joint"):
        dataclasses.replace(spec, default_open_q=(0.0,))
    with pytest.raises(CadGraspError, match="rigid"):
        dataclasses.replace(spec, T_root_palm=((2.0, 0, 0, 0), (0, 1.0, 0, 0), (0, 0, 1.0, 0), (0, 0, 0, 1.0)))


def test_register_a_user_hand_from_an_mjcf_path(box_scene):
    base = get_hand("allegro")
    path = str(base.mjcf_path())
    register_hand(
        "my_allegro", lambda: dataclasses.replace(base, name="my_allegro", asset=None, mjcf=path), overwrite=True
    )
    hm = HandModel("my_allegro")
    assert hm.link_names == HandModel("allegro").link_names
    with pytest.raises(CadGraspError, match="already registered"):
        register_hand("my_allegro", lambda: base)
