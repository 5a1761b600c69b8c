"""Every command against a table of bad inputs: exit code 2, one stderr line naming the culprit, no traceback.

Rows of commands whose CLI module is not converted yet are strict xfails: when a conversion makes one pass,
pytest reports XPASS as a failure, the signal to delete its mark. Each row must fail before any heavy work.
"""

import dataclasses
import shutil

import numpy as np
import pytest
import torch

from cadgrasp.cli.main import main
from cadgrasp.examples import BOX_GRASPS, BOX_SCENE

NO_CUDA = pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is present: --device cuda is valid here")


@pytest.fixture(scope="module")
def paths(tmp_path_factory) -> dict[str, str]:
    """Bad inputs on disk: an empty folder, truncated and garbage files, datasets holding them."""
    d = tmp_path_factory.mktemp("bad")
    (d / "empty").mkdir()
    text = BOX_SCENE.read_text()
    (d / "trunc.json").write_text(text[: len(text) // 2])
    (d / "garbage.npz").write_bytes(np.random.default_rng(0).bytes(300))
    (d / "wrong.npz").write_bytes(b"")
    np.savez(d / "wrong.npz", foo=np.zeros(3))  # a valid npz that is no grasp file
    # A dataset whose scene is truncated.
    (d / "ds_trunc").mkdir()
    (d / "ds_trunc" / "box.json").write_text(text[: len(text) // 2])
    # A dataset with a good scene, a garbage grasp file and a garbage IBS file.
    (d / "ds_garbage" / "grasps").mkdir(parents=True)
    (d / "ds_garbage" / "ibs").mkdir()
    shutil.copy(BOX_SCENE, d / "ds_garbage" / "box.json")
    shutil.copy(d / "garbage.npz", d / "ds_garbage" / "grasps" / "box.npz")
    shutil.copy(d / "garbage.npz", d / "ds_garbage" / "ibs" / "box.npz")
    p = {k.name.split(".")[0]: str(k) for k in d.iterdir()}
    p.update(missing=str(d / "missing.json"), scene=str(BOX_SCENE), grasps=str(BOX_GRASPS["leap"]), root=str(d))
    return p


# (id, argv with {placeholders} from `paths`, fragments the one error line must contain, marks)
ROWS = [
    # top level
    ("unknown-command", ["frobnicate"], ["invalid choice: 'frobnicate'"], ()),
    (
        "unknown-flag",
        ["hands", "list", "--frobnicate"],
        ["cadgrasp hands list: error: unrecognized", "--frobnicate"],
        (),
    ),
    ("no-command", [], ["required: COMMAND"], ()),
    # eval
    ("eval-missing-scene", ["eval", "{missing}", "{grasps}"], ["{missing}"], ()),
    ("eval-missing-grasps", ["eval", "{scene}", "{missing}"], ["{missing}"], ()),
    ("eval-truncated-scene", ["eval", "{trunc}", "{grasps}"], ["{trunc}"], ()),
    ("eval-garbage-npz", ["eval", "{scene}", "{garbage}"], ["{garbage}"], ()),
    ("eval-wrong-npz", ["eval", "{scene}", "{wrong}"], ["{wrong}"], ()),
    ("eval-folder-as-scene", ["eval", "{empty}", "{grasps}"], ["{empty}"], ()),
    ("eval-workers-0", ["eval", "{scene}", "{grasps}", "--workers", "0"], ["--workers"], ()),
    ("eval-mode", ["eval", "{scene}", "{grasps}", "--mode", "easy"], ["--mode", "easy"], ()),
    ("eval-unknown-flag", ["eval", "{scene}", "{grasps}", "--hnad", "x"], ["--hnad"], ()),
    # hands
    ("hands-check-unknown-hand", ["hands", "check", "--hand", "shadow"], ["--hand", "shadow", "registered"], ()),
    ("hands-check-fk-samples-0", ["hands", "check", "--hand", "leap", "--fk-samples", "0"], ["--fk-samples"], ()),
    ("hands-check-sim-seconds", ["hands", "check", "--hand", "leap", "--sim-seconds", "-1"], ["--sim-seconds"], ()),
    ("hands-unknown-subcommand", ["hands", "grip"], ["invalid choice: 'grip'"], ()),
    # assets
    ("assets-fetch-unknown", ["assets", "fetch", "hands/shadow"], ["hands/shadow", "hands/leap"], ()),
    (
        "assets-fetch-missing-wheel",
        ["assets", "fetch", "hands/leap", "--force", "--wheel", "{missing}"],
        ["{missing}"],
        (),
    ),
    # demo
    ("demo-unknown-hand", ["demo", "--hand", "shadow"], ["--hand", "shadow", "registered hands"], ()),
    ("demo-unknown-flag", ["demo", "--hnad", "leap"], ["--hnad"], ()),
    # scenes
    (
        "scenes-generate-count-0",
        ["scenes", "generate", "{root}/gen0", "--density", "loose", "--count", "0"],
        ["--count"],
        (),
    ),
    (
        "scenes-generate-density",
        ["scenes", "generate", "{root}/gen1", "--density", "packed", "--count", "1"],
        ["--density", "packed"],
        (),
    ),
    (
        "scenes-generate-objects-missing",
        ["scenes", "generate", "{root}/g2", "--density", "loose", "--count", "1", "--objects", "{missing}"],
        ["{missing}"],
        (),
    ),
    ("scenes-generate-no-count", ["scenes", "generate", "{root}/g3"], ["--count"], ()),
    ("scenes-render-empty", ["scenes", "render", "{empty}", "--views", "1"], ["{empty}", "scenes generate"], ()),
    ("scenes-render-missing", ["scenes", "render", "{missing}", "--views", "1"], ["{missing}", "scene files"], ()),
    ("scenes-render-truncated", ["scenes", "render", "{ds_trunc}", "--views", "1"], ["box.json"], ()),
    ("scenes-render-views-0", ["scenes", "render", "{ds_garbage}", "--views", "0"], ["--views"], ()),
    ("scenes-render-size", ["scenes", "render", "{ds_garbage}", "--size", "64"], ["--size", "640x480"], ()),
    ("scenes-render-backend", ["scenes", "render", "{ds_garbage}", "--backend", "vulkan"], ["--backend"], ()),
    ("scenes-show-missing", ["scenes", "show", "{missing}", "--out", "{root}/s.png"], ["{missing}"], ()),
    ("scenes-show-truncated", ["scenes", "show", "{trunc}", "--out", "{root}/s.png"], ["{trunc}"], ()),
    ("scenes-show-view", ["scenes", "show", "{scene}", "--view", "-1", "--out", "{root}/s.png"], ["--view"], ()),
    # synth
    ("synth-empty", ["synth", "{empty}"], ["{empty}", "scene files", "scenes generate"], ()),
    ("synth-missing", ["synth", "{missing}"], ["{missing}", "scenes generate"], ()),
    ("synth-unknown-hand", ["synth", "{ds_garbage}", "--hand", "shadow"], ["--hand", "registered hands"], ()),
    pytest.param(
        "synth-cuda", ["synth", "{ds_garbage}", "--device", "cuda"], ["--device", "cuda", "cpu"], (), marks=NO_CUDA
    ),
    ("synth-grasps-0", ["synth", "{ds_garbage}", "--grasps-per-object", "0"], ["--grasps-per-object"], ()),
    ("synth-batch-0", ["synth", "{ds_garbage}", "--batch", "0"], ["--batch"], ()),
    ("synth-iterations", ["synth", "{ds_garbage}", "--iterations", "-1"], ["--iterations"], ()),
    ("synth-workers-0", ["synth", "{ds_garbage}", "--workers", "0"], ["--workers"], ()),
    ("synth-preset", ["synth", "{ds_garbage}", "--preset", "fast"], ["--preset", "quick"], ()),
    # ibs
    ("ibs-empty", ["ibs", "label", "{empty}"], ["{empty}", "scenes generate"], ()),
    ("ibs-missing", ["ibs", "label", "{missing}"], ["{missing}"], ()),
    ("ibs-no-grasps", ["ibs", "label", "{ds_trunc}"], ["grasp file", "cadgrasp synth"], ()),
    ("ibs-garbage-grasps", ["ibs", "label", "{ds_garbage}"], ["box.npz"], ()),
    pytest.param(
        "ibs-cuda", ["ibs", "label", "{empty}", "--device", "cuda"], ["--device", "cuda", "cpu"], (), marks=NO_CUDA
    ),
    ("ibs-resolution-1", ["ibs", "label", "{ds_garbage}", "--resolution", "1"], ["--resolution"], ()),
    ("ibs-views", ["ibs", "label", "{ds_garbage}", "--views", "-3"], ["--views"], ()),
    ("ibs-show-empty", ["ibs", "show", "{empty}", "--out", "{root}/i.png"], ["{empty}"], ()),
    ("ibs-show-garbage", ["ibs", "show", "{ds_garbage}", "--out", "{root}/i.png"], ["box.npz"], ()),
    ("ibs-show-grasp", ["ibs", "show", "{ds_garbage}", "--grasp", "-1", "--out", "{root}/i.png"], ["--grasp"], ()),
    ("ibs-show-scene", ["ibs", "show", "{ds_garbage}", "--scene", "nope", "--out", "{root}/i.png"], ["--scene"], ()),
    # bench
    (
        "bench-eval-unknown-hand",
        ["bench", "eval", "--hand", "shadow"],
        ["--hand", "registered hands"],
        (),
    ),
    ("bench-eval-trials-0", ["bench", "eval", "--trials", "0"], ["--trials"], ()),
    ("bench-scenes-size", ["bench", "scenes", "--size", "64"], ["--size"], ()),
    ("bench-scenes-count-0", ["bench", "scenes", "--count", "0"], ["--count"], ()),
    ("bench-ibs-resolution-1", ["bench", "ibs", "--resolution", "1"], ["--resolution"], ()),
    pytest.param(
        "bench-ibs-cuda",
        ["bench", "ibs", "--device", "cuda"],
        ["--device", "cuda", "cpu"],
        (),
        marks=NO_CUDA,
    ),
    ("bench-synth-empty", ["bench", "synth", "{empty}"], ["{empty}", "scene"], ()),
    pytest.param(
        "bench-synth-cuda",
        ["bench", "synth", "--device", "cuda"],
        ["--device", "cuda", "cpu"],
        (),
        marks=NO_CUDA,
    ),
    ("bench-oracle-empty", ["bench", "oracle", "{empty}"], ["{empty}", "scene"], ()),
    (
        "bench-oracle-unknown-hand",
        ["bench", "oracle", "{ds_garbage}", "--hand", "shadow"],
        ["registered hands"],
        (),
    ),
    pytest.param(
        "bench-oracle-cuda",
        ["bench", "oracle", "{ds_garbage}", "--device", "cuda"],
        ["--device", "cuda"],
        (),
        marks=NO_CUDA,
    ),
    (
        "bench-oracle-particles-0",
        ["bench", "oracle", "{ds_garbage}", "--particles", "0"],
        ["--particles"],
        (),
    ),
]


def _param(row):
    if isinstance(row, type(pytest.param())):  # pytest.param(id, argv, fragments, marks, marks=...)
        rid, argv, fragments, marks = row.values
        return pytest.param(argv, fragments, id=rid, marks=[*row.marks, *marks])
    rid, argv, fragments, marks = row
    return pytest.param(argv, fragments, id=rid, marks=list(marks))


@pytest.mark.parametrize("argv, fragments", [_param(r) for r in ROWS])
def test_bad_input_is_one_line_and_exit_2(paths, capsys, argv, fragments):
    argv = [a.format(**paths) for a in argv]
    code = main(argv)  # an exception escaping here is a traceback for the user: the row fails
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err
    assert code == 2, f"exit code {code}; stderr: {err}"
    assert len(lines) == 1, f"expected one stderr line, got {len(lines)}:\n{err}"
    assert lines[0].startswith("cadgrasp"), lines[0]
    for frag in fragments:
        assert frag.format(**paths) in lines[0], f"{frag.format(**paths)!r} not in {lines[0]!r}"


def test_usage_errors_name_the_subcommand(capsys):
    assert main(["hands", "check", "--hand", "shadow"]) == 2
    line = capsys.readouterr().err.strip()
    assert line.startswith("cadgrasp hands check: error: argument --hand: unknown hand 'shadow'")
    assert line.endswith("(see cadgrasp hands check --help)")


def test_help_and_version_exit_0(capsys):
    assert main(["--version"]) == 0
    assert "cadgrasp" in capsys.readouterr().out
    assert main(["eval", "--help"]) == 0
    assert "(default: protocol)" in capsys.readouterr().out


def test_a_bug_still_shows_its_traceback(monkeypatch):
    import cadgrasp.cli.hands as hands

    def boom(args):
        raise RuntimeError("a bug, not bad input")

    monkeypatch.setattr(hands, "run_list", boom)
    with pytest.raises(RuntimeError, match="a bug"):
        main(["hands", "list"])


def test_hand_accepts_any_registered_hand(capsys):
    from cadgrasp.cli.main import build_parser
    from cadgrasp.kinematics import get_hand, register_hand
    from cadgrasp.kinematics.registry import _CACHE, _REGISTRY

    register_hand("leap_copy_cli", lambda: dataclasses.replace(get_hand("leap"), name="leap_copy_cli"))
    try:
        # No fixed choices: a hand registered after import parses; an unknown name lists it among the valid ones.
        assert build_parser().parse_args(["hands", "check", "--hand", "leap_copy_cli"]).hand == "leap_copy_cli"
        assert main(["hands", "check", "--hand", "nope"]) == 2
        assert "leap_copy_cli" in capsys.readouterr().err
    finally:
        _REGISTRY.pop("leap_copy_cli", None)
        _CACHE.pop("leap_copy_cli", None)
