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


def test_hands_check_fails_weak_servo_gains():
    """Gains 100x too weak cannot settle the check's joint step: tracking error becomes a problem."""
    spec = get_hand("leap")
    weak = dataclasses.replace(spec, gains=dataclasses.replace(spec.gains, kp=spec.gains.kp / 100))
    rep = check_hand(weak, sim_seconds=1.0, fk_samples=4)
    assert not rep["ok"]
    assert rep["sim_joint_tracking_error_rad"] > rep["max_tracking_error_rad"]
    assert any("off its target" in p and "servo gains" in p for p in rep["problems"]), rep["problems"]
    assert not any("drifted" in p for p in rep["problems"])


def _fake_entry_points(monkeypatch, tmp_path, module_text: str, value: str):
    """Make the registry see one ``cadgrasp.hands`` entry point backed by a module written to tmp_path."""
    from importlib.metadata import EntryPoint

    from cadgrasp.kinematics import registry

    (tmp_path / "my_hand_plugin.py").write_text(module_text)
    monkeypatch.syspath_prepend(str(tmp_path))
    ep = EntryPoint(name="plugin", value=value, group=registry.ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "entry_points", lambda group: [ep] if group == registry.ENTRY_POINT_GROUP else [])
    monkeypatch.setattr(registry, "_ENTRY_POINTS_LOADED", False)
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    monkeypatch.setattr(registry, "_CACHE", dict(registry._CACHE))
    monkeypatch.setattr(registry, "_FROM_ENTRY_POINT", {})
    monkeypatch.delitem(__import__("sys").modules, "my_hand_plugin", raising=False)
    return registry


PLUGIN = """
import dataclasses
from cadgrasp.kinematics import get_hand, register_hand

def make():
    return dataclasses.replace(get_hand("leap"), name="ep_leap")

def make_wrong():
    return 42
"""


def test_entry_point_callable_registers_a_hand_lazily(monkeypatch, tmp_path):
    registry = _fake_entry_points(monkeypatch, tmp_path, PLUGIN, "my_hand_plugin:make")
    assert "ep_leap" not in registry._REGISTRY  # nothing loaded before the first lookup
    assert get_hand("ep_leap").name == "ep_leap"
    assert "ep_leap" in list_hands()
    registry.load_entry_points(force=True)  # a reload replaces its own hand instead of failing
    assert get_hand("ep_leap").num_joints == 16


def test_entry_point_module_registers_on_import(monkeypatch, tmp_path):
    text = (
        PLUGIN
        + '\nregister_hand("ep_module_leap", lambda: dataclasses.replace(get_hand("leap"), name="ep_module_leap"))\n'
    )
    _fake_entry_points(monkeypatch, tmp_path, text, "my_hand_plugin")
    assert "ep_module_leap" in list_hands()
    assert get_hand("ep_module_leap").joint_names == get_hand("leap").joint_names


def test_broken_entry_point_names_the_plugin(monkeypatch, tmp_path):
    _fake_entry_points(monkeypatch, tmp_path, PLUGIN, "my_hand_plugin:make_wrong")
    with pytest.raises(CadGraspError, match="my_hand_plugin:make_wrong.*expected a HandSpec"):
        get_hand("nonexistent_hand")
    _fake_entry_points(monkeypatch, tmp_path, PLUGIN, "my_hand_plugin:missing")
    with pytest.raises(CadGraspError, match="cannot be imported"):
        list_hands()
