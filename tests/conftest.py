"""Shared fixtures. DEVICE comes from $CADGRASP_TEST_DEVICE (default cpu); GPU tests are marked ``gpu``."""

import os

# As `import cadgrasp` does: test modules that import mujoco first must still get headless EGL.
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
import torch

DEVICE = os.environ.get("CADGRASP_TEST_DEVICE", "cpu")
HANDS = ("leap", "allegro")
BENCH_TINY = [
    "--quick",
    "--size", "160x120",
    "--backend", "raycast",
    "--n-points", "3000",
    "--n-seeds", "32",
    "--wrist-top-k", "1",
    "--ibs-steps", "2",
    "--iterations", "10",
    "--particles", "2",
    "--oracle-ibs", "2",
]  # fmt: skip
"""The smallest `cadgrasp bench main|ablation|runtime` settings the tests run (add ``--seeds``)."""


def tiny_synth_request(**overrides):
    """The tiny synthesis request of the job tests (40 steps, 3 candidates per object, one round, one perturbed
    copy), under the rules before the judge's grasp-pose checks (``rules_before``): it tests the job's bookkeeping,
    and these runs keep a few grasps under those rules within seconds. ``overrides``: fields of the request."""
    from dataclasses import replace

    from cadgrasp.data.synth import SynthRequest, rules_before
    from cadgrasp.synthesis.synthesizer import SynthConfig
    from cadgrasp.synthesis.validate import RobustnessConfig, ValidationConfig

    base = SynthRequest(
        "leap",
        grasps_per_object=2,
        seed=3,
        batch=3,
        max_rounds=1,
        synth=SynthConfig(iterations=40),
        validation=ValidationConfig(robustness=RobustnessConfig(n=1, k=1)),
    )
    return replace(rules_before(base), **overrides)


def write_bench_dataset(root, grasps):
    """The tiny bench dataset of the bench tests in ``root``: the box scene as a loose scene with ``grasps``
    stored (for the oracle row) and as a dense one without."""
    from cadgrasp.data.layout import DatasetLayout
    from cadgrasp.examples import BOX_SCENE
    from cadgrasp.formats import load_scene, save_grasps, save_scene

    scene = load_scene(BOX_SCENE)
    for name, density in (("loose_00000", "loose"), ("dense_00000", "dense")):
        scene.name, scene.meta = name, {"density": density}
        save_scene(scene, root / f"{name}.json")
    save_grasps(grasps, DatasetLayout(root).grasps("loose_00000"))
    return root


def drop_sphere_into(asset, parts, radius_m=0.012):
    """A vessel (a mesh ``asset`` with its convex ``parts``, upright, its bottom on the table) and a sphere of
    ``radius_m`` dropped on its axis 3 cm above its rim, settled: (vessel's settled height, sphere's settled
    position (3,), the parts' lower and upper corners (3,) each) [m]."""
    import numpy as np

    from cadgrasp.scenes.generate import SceneGenConfig, settle
    from cadgrasp.structures import PrimitiveAsset, Scene, SceneObject

    V = np.concatenate([p[0] for p in parts])
    lo, hi = V.min(0), V.max(0)
    up = np.array([1.0, 0.0, 0.0, 0.0])
    vessel = SceneObject("vessel", asset, np.array([0.0, 0.0, -lo[2]]), up, mass=0.3)
    ball = SceneObject(
        "ball", PrimitiveAsset("sphere", (radius_m,)), np.array([0, 0, hi[2] - lo[2] + 0.03]), up, mass=0.02
    )
    result = settle(Scene([vessel, ball], name="drop"), SceneGenConfig(settle_max_s=4.0))
    assert result is not None, "the drop did not settle"
    settled, _ = result
    return float(settled.objects[0].position[2]), settled.objects[1].position, lo, hi


def labelled_box_folder(root, grasps):
    """``root`` as a dataset folder of the bundled box scene with ``grasps``: 2 rendered views (160 x 120, ray cast),
    graspness and IBS labels of every view (the tiny folder the stage-1 benches and releases are tested on)."""
    import shutil

    from cadgrasp.data.graspness import compute_dataset_graspness
    from cadgrasp.data.ibs_labels import IBSDatasetConfig, compute_dataset_ibs
    from cadgrasp.data.layout import DatasetLayout
    from cadgrasp.data.render import RenderConfig, render_scenes
    from cadgrasp.examples import BOX_SCENE
    from cadgrasp.formats import save_grasps
    from cadgrasp.threads import torch_threads

    shutil.copy(BOX_SCENE, root / "box_scene.json")
    save_grasps(grasps, DatasetLayout(root).grasps("box_scene"))
    render_scenes(root, RenderConfig(views=2, size=(160, 120), backend="raycast"))
    with torch_threads(1):
        compute_dataset_graspness(root)
        compute_dataset_ibs(root, IBSDatasetConfig(views="all"))
    return root


def pytest_collection_modifyitems(config, items):
    """Test tiers: ``long`` and ``gpu`` tests run only when a ``-m`` expression names them (``pytest -m long``);
    every other test runs in ``pytest`` (CI, ``make test``: the fast and the ``slow`` tier), and ``pytest -m "not
    slow"`` is the fast tier of the edit-test loop."""
    expr = config.option.markexpr or ""
    keep, dropped = [], []
    for item in items:
        named = [m for m in ("long", "gpu") if m in item.keywords and m not in expr]
        (dropped if named else keep).append(item)
    if dropped:
        config.hook.pytest_deselected(items=dropped)
        items[:] = keep
    if not torch.cuda.is_available():
        skip = pytest.mark.skip(reason="CUDA not available")
        for item in items:
            if "gpu" in item.keywords:
                item.add_marker(skip)


@pytest.fixture(scope="session")
def box_scene():
    from cadgrasp.examples import BOX_SCENE
    from cadgrasp.formats import load_scene

    return load_scene(BOX_SCENE)


@pytest.fixture(scope="session")
def box_grasps():
    from cadgrasp.examples import BOX_GRASPS
    from cadgrasp.formats import load_grasps

    return {h: load_grasps(p) for h, p in BOX_GRASPS.items()}


@pytest.fixture(scope="session")
def turned_box_grasps(box_scene, box_grasps):
    """The bundled LEAP box grasp and its copies turned by 90, 180, 270 deg about the box's vertical axis (the box
    is square in x-y, so they grasp it alike), with grasp points as synthesis stores them. Copy before changing."""
    import numpy as np

    from cadgrasp.ibs.labels import IBSLabeler

    g = box_grasps["leap"].subset(np.zeros(4, dtype=int))
    for k in range(4):
        c, s = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
        Rz = np.eye(4)
        Rz[:2, :2] = [[c, -s], [s, c]]
        g.T_table_wrist[k] = Rz @ g.T_table_wrist[k]
    g.point, _ = IBSLabeler(box_scene, "leap").grasp_points(g)
    return g


@pytest.fixture(scope="session")
def box_root(tmp_path_factory, turned_box_grasps):
    """A training dataset: the bundled box scene with its LEAP grasp turned by 0/90/180/270 deg, 2 rendered views
    (160 x 120, ray cast), graspness labels. Read only."""
    import shutil

    from cadgrasp.data.graspness import compute_dataset_graspness
    from cadgrasp.data.layout import DatasetLayout
    from cadgrasp.data.render import RenderConfig, render_scenes
    from cadgrasp.examples import BOX_SCENE
    from cadgrasp.formats import save_grasps

    r = tmp_path_factory.mktemp("box_root")
    shutil.copy(BOX_SCENE, r / "box_scene.json")
    save_grasps(turned_box_grasps, DatasetLayout(r).grasps("box_scene"))
    render_scenes(r, RenderConfig(views=2, size=(160, 120), backend="raycast"))
    compute_dataset_graspness(r)
    return r


def assert_same_grasps(a: dict, b: dict) -> None:
    """Two ``{file name: [arrays and values]}`` digests of grasp files are equal, arrays bit for bit."""
    assert a.keys() == b.keys()
    for name in a:
        for x, y in zip(a[name], b[name]):
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y)
            else:
                assert x == y
