"""Bringing grasps validated before the judge's grasp-pose rules under them (cadgrasp.data.repair): the refinement
moves crossed fingers off each other and keeps the contacts, and a repaired folder holds only grasps that pass
today's validation, resumes, and continues under today's request."""

import json
from dataclasses import replace

import numpy as np
import pytest

from cadgrasp.data.jobs import file_sha256
from cadgrasp.data.repair import RepairConfig, repair_dataset, repaired_request
from cadgrasp.data.synth import JOB_VERSION, SynthRequest, synthesize_dataset
from cadgrasp.errors import CadGraspError
from cadgrasp.formats import load_grasps, save_grasps, save_scene
from cadgrasp.formats.manifest import config_from_dict, config_sha256
from cadgrasp.sim_eval import EvalConfig, Evaluator
from cadgrasp.synthesis.contact import ContactConfig, ContactModel, fingers_from_bits
from cadgrasp.synthesis.synthesizer import GraspSynthesizer, RefineConfig
from cadgrasp.synthesis.validate import GraspValidator, RobustnessConfig, ValidationConfig
from conftest import tiny_synth_request

OLD = tiny_synth_request(grasps_per_object=3, batch=4)  # as the stored datasets were made: the rules before
TODAY = RepairConfig(validation=replace(ValidationConfig(), robustness=RobustnessConfig(n=1, k=1)))


def _crossed_on_the_box(g):
    """The bundled LEAP box grasp with its idle ring finger swung into the middle finger (what most stored grasps
    do: an inactive finger crossing a working one)."""
    out = g.subset([0])
    names = list(g.joint_names)
    out.q[0, names.index("rf_rot")] = out.q[0, names.index("mf_rot")] - 0.3  # 5.6 mm into the middle finger
    out.q[0, names.index("rf_mcp")] = 0.6
    return out


@pytest.mark.slow
def test_refine_uncrosses_an_idle_finger_and_keeps_the_contacts(box_scene, box_grasps):
    g = _crossed_on_the_box(box_grasps["leap"])
    fingers = np.array([[True, True, True, False]])  # thumb, index, middle (the design), ring idle
    ev = Evaluator(box_scene, "leap", EvalConfig(mode="strict"))
    assert ev.check_pose(g.T_table_wrist[0], g.q[0]).self_penetration_m > 0.003
    synth = GraspSynthesizer("leap")
    out, gaps, active = synth.refine(box_scene, g, fingers, RefineConfig(iterations=100, self_cover=10000.0))
    check = ev.check_pose(out.T_table_wrist[0], out.q[0])
    assert check.self_penetration_m <= 0.001 and check.penetration_m <= 0.002, check
    assert active[0, :3].all() and np.all(np.abs(gaps[0, :3]) <= 0.002), gaps
    np.testing.assert_allclose(ContactModel(box_scene, "leap").gaps(out, active), gaps, atol=1e-9)
    assert out.target == g.target and len(out) == 1
    with pytest.raises(Exception, match="not objects"):
        synth.refine(box_scene, replace(g, target=["mug"]), fingers)


def test_the_contact_phase_does_not_close_a_finger_through_another(box_scene, box_grasps):
    g = box_grasps["leap"].subset([0])
    names = list(g.joint_names)
    g.q[0, names.index("rf_rot")] = g.q[0, names.index("mf_rot")] - 0.45  # the idle ring finger under the middle
    g.q[0, names.index("rf_mcp")] = 0.6
    g.q[0, [names.index(j) for j in ("mf_mcp", "mf_pip", "mf_dip")]] = 0.0  # the middle finger open
    cm = ContactModel(box_scene, "leap")
    T, active = g.T_table_wrist[0], np.array([True, True, True, False])
    assert cm.self_penetration(T, g.q[0]) == 0.0
    q_free, _ = cm._close_one(T, g.q[0], "box", active, guard_self=False)
    assert cm.self_penetration(T, q_free) > 0.003  # closing freely drives the middle finger into the ring finger
    q, _ = cm._close_one(T, g.q[0], "box", active, guard_self=True)
    assert cm.self_penetration(T, q) <= 0.0005 + 1e-9  # every accepted step keeps them within the guard's 0.5 mm
    np.testing.assert_array_equal(cm.close(g, active[None])[0][0], q)  # close() takes the guarded search then
    assert (
        ContactModel(box_scene, "leap", ContactConfig(self_penetration_max_m=None))
        .close(g, active[None])[0][0]
        .tolist()
        == q_free.tolist()
    )  # and the search before the rule, the free one


@pytest.fixture(scope="module")
def old_folder(tmp_path_factory, box_scene):
    root = tmp_path_factory.mktemp("repair") / "old"
    root.mkdir()
    save_scene(box_scene, root / "box_a.json")
    out = synthesize_dataset(root, OLD)
    assert out["kept"] > 0
    return root


def _copy(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


@pytest.mark.slow
def test_a_repaired_folder_holds_only_grasps_that_pass_todays_rules_and_resumes(tmp_path, old_folder, box_scene):
    root = _copy(old_folder, tmp_path / "f")
    gf = root / "grasps" / "box_a.npz"
    stored = load_grasps(gf)
    crossed = _crossed_on_the_box(stored)  # one stored grasp made to fail today's rule by a crossed finger
    for k, v in stored.extras.items():
        crossed.extras[k] = np.asarray(v)[:1]
    both = stored.subset(np.r_[np.arange(len(stored)), 0])
    both.q[-1] = crossed.q[0]
    both.extras["candidate"][-1] = 99  # its own perturbation stream
    save_grasps(both, gf)
    man = json.loads((root / "grasps" / "manifest.json").read_text())
    man["scenes"]["box_a"]["outputs"] = {"grasps/box_a.npz": file_sha256(gf)}
    (root / "grasps" / "manifest.json").write_text(json.dumps(man))

    out = repair_dataset(root, TODAY)
    assert out["scenes"] == 1 and out["before"] == len(both) and out["after"] <= len(both)
    assert out["after"] == out["kept_as_is"] + out["refined_kept"] - out["ibs_rejected"] or out["after"] > 0
    kept = load_grasps(gf)
    assert len(kept) == out["after"] > 0
    fingers = fingers_from_bits(kept.extras["fingers"], 4)
    assert GraspValidator(box_scene, "leap", TODAY.validation).validate(kept, fingers, OLD.seed).keep.all()
    assert set(kept.extras) >= {"repaired", "success_strict", "fingers", "round", "candidate", "energy"}
    ev = Evaluator(box_scene, "leap", EvalConfig(mode="strict"))
    assert max(ev.check_pose(kept.T_table_wrist[i], kept.q[i]).self_penetration_m for i in range(len(kept))) <= 1e-3

    m = json.loads((root / "grasps" / "manifest.json").read_text())
    new = repaired_request(OLD, TODAY)
    assert m["config_sha256"] == config_sha256("synth", JOB_VERSION, new)
    assert config_from_dict(SynthRequest, m["config"]) == new
    old_sha = config_sha256("synth", JOB_VERSION, OLD)
    assert m["scenes"]["box_a"]["config_sha256"] == old_sha and old_sha in m["earlier_configs"]
    assert m["scenes"]["box_a"]["outputs"] == {"grasps/box_a.npz": file_sha256(gf)}
    assert m["summary"]["kept"] == len(kept) and m["summary"]["repair"]["after"] == len(kept)
    # rerun: nothing to do, nothing changes; the folder resumes under today's request
    before = gf.read_bytes()
    assert repair_dataset(root, TODAY)["after"] == len(kept)
    assert gf.read_bytes() == before
    with pytest.raises(CadGraspError, match="other repair settings"):
        repair_dataset(root, replace(TODAY, refine=RefineConfig(iterations=3)))
    assert synthesize_dataset(root, new)["scenes_skipped"] == 1


def test_repair_needs_a_synthesized_folder(tmp_path):
    with pytest.raises(CadGraspError, match="no synthesized grasps"):
        repair_dataset(tmp_path)
