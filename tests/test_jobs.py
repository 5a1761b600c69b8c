"""The job runner: resume after an interruption, refuse stale outputs, config.json, progress, seed rule."""

import json
import shutil
from dataclasses import dataclass

import numpy as np
import pytest

import cadgrasp.data.jobs as jobs
from cadgrasp.data.generate import GenerateConfig, generate_scenes
from cadgrasp.data.ibs_labels import IBSDatasetConfig, compute_dataset_ibs
from cadgrasp.data.layout import RESERVED, DatasetLayout
from cadgrasp.data.render import RenderConfig, render_scenes, view_pose
from cadgrasp.errors import CadGraspError, FormatError
from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
from cadgrasp.formats.ibs import load_ibs
from cadgrasp.formats.manifest import config_sha256, load_job_config
from cadgrasp.formats.views import load_view
from cadgrasp.scenes.generate import SceneGenConfig

RENDER = RenderConfig(views=2, size=(32, 24), backend="raycast")


def _interrupt_after(monkeypatch, n: int) -> None:
    """Make the runner raise KeyboardInterrupt once ``n`` scenes were recorded in this run."""
    real = jobs.JobRunner.record
    count = {"n": 0}

    def record(self, *a, **kw):
        if count["n"] == n:
            raise KeyboardInterrupt
        count["n"] += 1
        return real(self, *a, **kw)

    monkeypatch.setattr(jobs.JobRunner, "record", record)


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*.npz"))} | {
        p.name: p.read_bytes() for p in sorted(root.glob("*.json")) if p.name not in RESERVED
    }


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    root = tmp_path_factory.mktemp("full")
    generate_scenes(root, "loose", "primitives", 2, seed=5)
    render_scenes(root, RENDER)
    return root


def test_interrupted_generate_and_render_resume_byte_identical(tmp_path, monkeypatch, uninterrupted):
    root = tmp_path / "resumed"
    _interrupt_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        generate_scenes(root, "loose", "primitives", 2, seed=5)
    # stopped between writing scene 1 and recording it: the manifest lists scene 0 only, scene 1 is redone
    assert list(json.loads((root / "generate-loose.manifest.json").read_text())["scenes"]) == ["loose_00000"]
    monkeypatch.undo()
    s = generate_scenes(root, "loose", "primitives", 2, seed=5)
    assert (s["generated"], s["skipped"]) == (1, 1)

    _interrupt_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        render_scenes(root, RENDER)
    monkeypatch.undo()
    r = render_scenes(root, RENDER)
    assert (r["views_written"], r["views_skipped"]) == (2, 2)
    got, want = _files(root), _files(uninterrupted)
    assert sorted(got) == sorted(want) and len(want) == 2 + 4
    assert all(got[k] == want[k] for k in want)  # byte-identical
    assert not list(root.rglob("*.tmp"))


def test_other_config_is_refused_and_overwrite_recomputes(tmp_path, uninterrupted):
    root = tmp_path / "d"
    shutil.copytree(uninterrupted, root)
    with pytest.raises(CadGraspError, match=r"differing: seed.*--overwrite"):
        generate_scenes(root, "loose", "primitives", 2, seed=6)
    with pytest.raises(CadGraspError, match=r"differing: size.*--overwrite"):
        render_scenes(root, RenderConfig(views=2, size=(40, 30), backend="raycast"))
    r = render_scenes(root, RenderConfig(views=2, size=(40, 30), backend="raycast"), overwrite=True)
    assert r["views_written"] == 4 and load_view(DatasetLayout(root).view("loose_00000", 1)).depth.shape == (30, 40)
    cfg = load_job_config(DatasetLayout(root).config("render"), RenderConfig)
    assert cfg == RenderConfig(views=2, size=(40, 30), backend="raycast")
    g = load_job_config(DatasetLayout(root).config("generate-loose"), GenerateConfig)
    assert g == GenerateConfig("loose", "primitives", 5, "train", scene=SceneGenConfig())
    m = json.loads(DatasetLayout(root).manifest("render").read_text())
    assert m["config_sha256"] == config_sha256("render", 2, cfg) and m["scenes"]["loose_00000"]["status"] == "done"


def test_changed_or_missing_outputs_and_inputs_are_redone(tmp_path, uninterrupted):
    root = tmp_path / "d"
    shutil.copytree(uninterrupted, root)
    lay = DatasetLayout(root)
    lay.view("loose_00001", 0).write_bytes(b"junk")  # a corrupted output
    r = render_scenes(root, RENDER)
    assert (r["views_written"], r["views_skipped"]) == (2, 2)
    assert lay.view("loose_00001", 0).read_bytes() == DatasetLayout(uninterrupted).view("loose_00001", 0).read_bytes()
    scene = json.loads(lay.scene("loose_00000").read_text())
    scene["name"] = "edited"
    lay.scene("loose_00000").write_text(json.dumps(scene))  # a changed input
    assert render_scenes(root, RENDER)["scenes_done"] == 1


def test_progress_callback_and_old_manifests(tmp_path, uninterrupted):
    calls = []
    render_scenes(uninterrupted, RENDER, progress=lambda done, total, note: calls.append((done, total, note)))
    assert calls == [(2, 2, "")]  # everything up to date: one call at the start
    root = tmp_path / "old"
    root.mkdir()
    shutil.copy(BOX_SCENE, root / "box.json")
    (root / "manifest.json").write_text(json.dumps({"format": "cadgrasp.scene_set", "version": 1}))
    with pytest.raises(FormatError, match="cadgrasp.data.migrate"):
        generate_scenes(root, "loose", "primitives", 1)


def test_a_view_depends_only_on_seed_scene_and_index():
    a = view_pose("dense_00003", 3, seed=0)
    assert np.array_equal(a, view_pose("dense_00003", 3, seed=0))
    assert not np.allclose(a, view_pose("dense_00003", 2, seed=0))
    assert not np.allclose(a, view_pose("dense_00004", 3, seed=0))
    assert not np.allclose(a, view_pose("dense_00003", 3, seed=1))


@pytest.fixture(scope="module")
def ibs_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("ibs")
    shutil.copy(BOX_SCENE, root / "box.json")
    (root / "grasps").mkdir()
    shutil.copy(BOX_GRASPS["leap"], root / "grasps" / "box.json")
    render_scenes(root, RenderConfig(views=4, size=(64, 48), backend="raycast"))
    return root


@pytest.mark.slow
def test_ibs_labels_are_not_reused_after_a_grid_change(tmp_path, ibs_folder):
    root = tmp_path / "d"
    shutil.copytree(ibs_folder, root)
    coarse = IBSDatasetConfig().with_resolution(12)
    s = compute_dataset_ibs(root, coarse)
    assert s["ibs_written"] == 1 and s["resolution"] == 12
    assert compute_dataset_ibs(root, coarse)["scenes_skipped"] == 1
    fine = IBSDatasetConfig().with_resolution(16)
    with pytest.raises(CadGraspError, match=r"labels\.grid\.resolution.*--overwrite"):
        compute_dataset_ibs(root, fine)
    s = compute_dataset_ibs(root, fine, overwrite=True)
    assert s["ibs_written"] == 1 and s["scenes_skipped"] == 0
    (item,), _, _ = load_ibs(DatasetLayout(root).ibs("box"))
    assert item.resolution == 16


@pytest.mark.slow
def test_ibs_visibility_of_a_view_does_not_depend_on_the_selection(tmp_path, ibs_folder):
    a, b = tmp_path / "a", tmp_path / "b"
    shutil.copytree(ibs_folder, a)
    shutil.copytree(ibs_folder, b)
    cfg = IBSDatasetConfig().with_resolution(12)
    compute_dataset_ibs(a, IBSDatasetConfig(cfg.labels, views="all"))
    compute_dataset_ibs(b, IBSDatasetConfig(cfg.labels, views="3,0"))
    _, vis_a, names_a = load_ibs(DatasetLayout(a).ibs("box"))
    _, vis_b, names_b = load_ibs(DatasetLayout(b).ibs("box"))
    assert names_a == [f"view_{k:04d}.npz" for k in range(4)] and names_b == ["view_0000.npz", "view_0003.npz"]
    np.testing.assert_array_equal(vis_b, vis_a[[0, 3]])
    assert IBSDatasetConfig(views="3, 0,3").views == "0,3"


@dataclass(frozen=True)
class _Toy:
    n: int = 1
    name: str = "a"


def _toy_grows(old: dict, new: dict) -> bool:
    return old["name"] == new["name"] and new["n"] >= old["n"]


def test_a_config_that_grows_the_set_keeps_the_finished_scenes(tmp_path):
    lay = DatasetLayout(tmp_path)
    done = []

    def work(scene):
        done.append(scene)
        p = lay.job_dir("synth") / f"{scene}.txt"
        p.write_text(scene)
        return [p], {"n": 1}

    def runner(cfg, scenes, grow=False):
        return jobs.JobRunner(lay, "synth", 1, cfg, scenes, grows=_toy_grows, grow=grow)

    r = runner(_Toy(1), ["s0"])
    r.run(work)
    r.finish({})
    with pytest.raises(
        CadGraspError, match=r"differing: n\); these settings only grow the set: pass --grow to keep its 1"
    ):
        runner(_Toy(2), ["s0", "s1"])
    with pytest.raises(CadGraspError, match=r"differing: n, name\); rerun") as e:  # not a growth: no --grow hint
        runner(_Toy(2, "b"), ["s0"], grow=True)
    assert "--grow" not in str(e.value)
    r = runner(_Toy(2), ["s0", "s1"], grow=True)
    assert (r.todo, r.skipped) == (["s1"], ["s0"])
    r.run(work)
    r.finish({})
    assert done == ["s0", "s1"]  # s0 was not redone
    sha1, sha2 = config_sha256("synth", 1, _Toy(1)), config_sha256("synth", 1, _Toy(2))
    m = json.loads(lay.manifest("synth").read_text())
    assert m["config_sha256"] == sha2 and load_job_config(lay.config("synth"), _Toy) == _Toy(2)
    assert m["scenes"]["s0"]["config_sha256"] == sha1 and "config_sha256" not in m["scenes"]["s1"]
    assert m["earlier_configs"] == {sha1: {"job_version": 1, "config": {"n": 1, "name": "a"}}}
    # the grown folder resumes under its new config without --grow, refuses to shrink back, and grows again
    assert runner(_Toy(2), ["s0", "s1"]).todo == []
    with pytest.raises(CadGraspError, match=r"differing: n\); rerun"):
        runner(_Toy(1), ["s0"], grow=True)
    runner(_Toy(3), ["s0", "s1"], grow=True).flush()
    m = json.loads(lay.manifest("synth").read_text())
    assert set(m["earlier_configs"]) == {sha1, sha2}
    assert (m["scenes"]["s0"]["config_sha256"], m["scenes"]["s1"]["config_sha256"]) == (sha1, sha2)
    # a job without a growth rule refuses as before
    with pytest.raises(CadGraspError, match=r"differing: n\); rerun"):
        jobs.JobRunner(lay, "synth", 1, _Toy(4), ["s0"], grow=True)
