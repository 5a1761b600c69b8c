"""The Ray backend of the data jobs: the same files and manifests as a local run, a killed worker's scene rerun.

A two-CPU Ray head is started inside the test on 127.0.0.1 (``ray start --head --block`` in its own process
group, with a token made here; killed by its group id and its temp folder removed afterwards) and joined
by ADDRESS, as a cluster would be. Without Ray installed only the missing-extra error is tested.
"""

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import pytest

from cadgrasp.cli.main import main
from cadgrasp.data.executor import LOOPBACK_ENV, RayExecutor, ScenesLost, SerialExecutor
from cadgrasp.data.generate import generate_scenes
from cadgrasp.data.graspness import compute_dataset_graspness
from cadgrasp.data.ibs_labels import IBSDatasetConfig, compute_dataset_ibs
from cadgrasp.data.jobs import JobRunner
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.render import JOB_VERSION as RENDER_VERSION
from cadgrasp.data.render import RenderConfig, RenderWork, render_scenes
from cadgrasp.data.synth import SynthRequest, synthesize_dataset
from cadgrasp.synthesis.synthesizer import SynthConfig
from cadgrasp.synthesis.validate import RobustnessConfig, ValidationConfig
from conftest import BENCH_TINY, write_bench_dataset

RENDER = RenderConfig(views=1, size=(32, 24), backend="raycast")
TINY = SynthRequest(
    "leap",
    grasps_per_object=1,
    seed=3,
    batch=3,
    max_rounds=1,
    synth=SynthConfig(iterations=40),
    validation=ValidationConfig(robustness=RobustnessConfig(n=1, k=1)),
)
START_TIMEOUT_S = 90


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_address():
    """HOST:PORT of a 2-CPU Ray head on the loopback address, stopped when the module's tests are done."""
    mp = pytest.MonkeyPatch()
    # Ray >= 2.5x enables token authentication: the head and this driver share a token made for the test.
    mp.setenv("RAY_AUTH_TOKEN", secrets.token_hex(32))
    mp.setenv(LOOPBACK_ENV, "0")  # every Ray process on 127.0.0.1 (read when ray is imported, so first)
    mp.delenv("RAY_ADDRESS", raising=False)
    if "ray" in sys.modules and os.environ.get(LOOPBACK_ENV) != "0":
        pytest.skip("ray was imported before the loopback setting could apply")
    pytest.importorskip("ray")
    tmp = tempfile.mkdtemp(prefix="cgray", dir="/tmp")  # short: Ray's socket paths have a length limit
    port = _free_port()
    ray_bin = Path(sys.executable).with_name("ray")
    cmd = [str(ray_bin), "start", "--head", "--block", "--node-ip-address", "127.0.0.1", "--port", str(port)]
    cmd += ["--num-cpus", "2", "--include-dashboard=false", "--disable-usage-stats", "--temp-dir", tmp]
    log = open(Path(tmp) / "head.log", "wb")
    head = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=os.environ.copy())
    try:
        t0 = time.monotonic()
        while True:  # the GCS port answers once the head is up
            if head.poll() is not None:
                pytest.fail(f"ray start failed: {(Path(tmp) / 'head.log').read_text()[-2000:]}")
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if time.monotonic() - t0 > START_TIMEOUT_S:
                    pytest.fail("the Ray head did not come up in time")
                time.sleep(0.5)
        yield f"127.0.0.1:{port}"
    finally:
        import ray

        ray.shutdown()
        try:
            head.send_signal(signal.SIGTERM)  # `ray start --block` drains, then stops its raylet, GCS, workers
            head.wait(60)
        except subprocess.TimeoutExpired:
            pass
        try:
            os.killpg(head.pid, signal.SIGKILL)  # whatever of its process group is left
        except ProcessLookupError:
            pass
        head.wait(10)
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)
        mp.undo()


def _files(root: Path) -> dict[str, bytes]:
    """Every output file (scenes, views, grasps, labels), not the job manifests and configs."""
    skip = {"manifest.json", "config.json"}
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name not in skip and not p.name.endswith((".manifest.json", ".config.json"))
    }


def _manifest_hashes(root: Path) -> dict[str, dict]:
    """Per job manifest: per scene, its input and output hashes (stats hold timings, which differ)."""
    out = {}
    for m in sorted([*root.glob("*.manifest.json"), *root.glob("*/manifest.json")]):
        d = json.loads(m.read_text())
        out[m.relative_to(root).as_posix()] = {
            "config_sha256": d["config_sha256"],
            "scenes": {s: (e["inputs"], e["outputs"]) for s, e in d["scenes"].items()},
        }
    return out


SMOKE = replace(TINY, batch=1, synth=SynthConfig(iterations=5))
"""The cheapest synthesis: it may keep no grasp (an empty grasp file is still a file to compare)."""


def _tiny_dataset(root: Path, executor=None, request: SynthRequest = SMOKE, seed: int = 5) -> None:
    generate_scenes(root, "loose", "primitives", 2, seed=seed, executor=executor)
    render_scenes(root, RENDER, executor=executor)
    synthesize_dataset(root, request, executor=executor)
    if request is not SMOKE:  # graspness and IBS read the grasps (the smoke run's may be empty)
        compute_dataset_graspness(root, executor=executor)
        compute_dataset_ibs(root, IBSDatasetConfig(views="all").with_resolution(16), executor=executor)


def _same_as_local(tmp_path: Path, ray_address: str, **kw) -> Path:
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    _tiny_dataset(local, **kw)
    ex = RayExecutor(ray_address)
    with ex:  # one connection for every job, as `cadgrasp synth --ray` holds one for synth + graspness
        assert ex.workers == 2 and not ex.started
        _tiny_dataset(on_ray, ex, **kw)
    want, got = _files(local), _files(on_ray)
    assert sorted(got) == sorted(want)
    assert all(got[k] == want[k] for k in want), [k for k in want if got[k] != want[k]]
    assert _manifest_hashes(on_ray) == _manifest_hashes(local)
    assert json.loads((on_ray / "grasps" / "manifest.json").read_text())["executor"] == "ray"
    assert not list(on_ray.rglob("*.tmp"))
    return on_ray


@pytest.mark.slow
def test_jobs_on_ray_write_the_local_files(tmp_path, ray_address):
    root = _same_as_local(tmp_path, ray_address)
    assert len(list(root.glob("loose_*.json"))) == 2 and len(list((root / "grasps").glob("*.npz"))) == 2


@pytest.mark.long
def test_synthesis_graspness_and_ibs_on_ray_write_the_local_files(tmp_path, ray_address):
    root = _same_as_local(tmp_path, ray_address, request=TINY, seed=4)  # seed 4: both scenes keep a grasp
    assert len(list((root / "graspness").rglob("*.npz"))) == 2 and len(list((root / "ibs").glob("*.npz"))) == 2


class CrashOnce:
    """A job's work that kills its worker process the first time it handles ``scene`` (a marker file records
    the first try), as a node running out of memory would."""

    def __init__(self, work, scene: str, marker: Path) -> None:
        self.work, self.scene, self.marker = work, scene, marker

    def __call__(self, name: str):
        if name == self.scene and not self.marker.exists():
            self.marker.write_text(str(os.getpid()))
            os._exit(1)
        return self.work(name)


def _render_runner(root: Path) -> JobRunner:
    layout = DatasetLayout(root)
    return JobRunner(layout, "render", RENDER_VERSION, RENDER, layout.scene_names(), lambda s: [layout.scene(s)])


@pytest.mark.slow
def test_a_killed_worker_loses_only_its_scene_which_is_rerun(tmp_path, ray_address):
    import ray.cloudpickle

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import this test module
    root, ref = tmp_path / "d", tmp_path / "ref"
    generate_scenes(ref, "loose", "primitives", 2, seed=5)
    render_scenes(ref, RENDER)
    shutil.copytree(ref, root, ignore=shutil.ignore_patterns("views"))
    marker = tmp_path / "crashed_once"
    # one connection for the whole test (its worker processes are reused); the executors below join it
    with RayExecutor(ray_address):
        # the CLI with --ray ADDRESS writes the local files
        args = ["scenes", "render", str(root), "--views", "1", "--size", "32", "24", "--backend", "raycast"]
        assert main([*args, "--ray", ray_address]) == 0
        assert _files(root) == _files(ref) and _manifest_hashes(root) == _manifest_hashes(ref)
        shutil.rmtree(root / "views")

        # the worker handling loose_00001 dies; Ray reruns the task and the job completes with the same files
        runner = _render_runner(root)
        with RayExecutor(ray_address, max_retries=1) as ex:
            runner.run(CrashOnce(RenderWork(root, RENDER), "loose_00001", marker), ex)
        assert marker.is_file() and int(marker.read_text()) != os.getpid()  # it died in a worker, not here
        assert _files(root) == _files(ref) and _manifest_hashes(root) == _manifest_hashes(ref)

        # no retries left: the scene is reported lost, the other one is recorded, and a rerun finishes the job
        shutil.rmtree(root / "views")
        marker.unlink()
        runner = _render_runner(root)
        with RayExecutor(ray_address, max_retries=0) as ex, pytest.raises(ScenesLost, match="loose_00001.*rerun"):
            runner.run(CrashOnce(RenderWork(root, RENDER), "loose_00001", marker), ex)
    assert list(json.loads((root / "views" / "manifest.json").read_text())["scenes"]) == ["loose_00000"]
    s = render_scenes(root, RENDER)
    assert (s["scenes_done"], s["scenes_skipped"]) == (1, 1)
    assert _files(root) == _files(ref)


def test_ray_flag_without_ray_names_the_extra(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    code = main(["scenes", "generate", str(tmp_path / "d"), "--count", "1", "--density", "loose", "--ray"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and 'pip install -e ".[ray]"' in err[0], err
    assert not (tmp_path / "d").exists()  # refused before any work


def _without_timings(d):
    if isinstance(d, dict):
        return {k: _without_timings(v) for k, v in d.items() if not k.startswith("seconds")}
    return d


@pytest.mark.long
def test_bench_oracle_on_ray_reports_the_local_results(ray_address, capsys):
    data = Path(__file__).resolve().parents[1] / "examples" / "oracle_boxes"
    args = ["bench", "oracle", str(data), "--max-grasps", "2", "--iterations", "4", "--no-ablations", "--json"]
    assert main(args) == 0
    local = json.loads(capsys.readouterr().out)
    assert main([*args, "--ray", ray_address]) == 0
    on_ray = json.loads(capsys.readouterr().out)
    assert _without_timings(on_ray) == _without_timings(local)


BENCH_ONE_SEED = [*BENCH_TINY, "--seeds", "1"]
"""``tests/test_bench_main.py``'s tiny settings, one seed."""


def _bench_results(r: dict) -> dict:
    """A ``bench main --json`` report without what may differ between runs: timings (per record, the runtime
    table, the wall time), the code revision (another commit may land between the two runs) and the run
    folder's file names."""
    drop = {"timings", "runtime", "wall_s", "code", "files"}
    return {k: v for k, v in r.items() if k not in drop} | {
        "grasps": [{k: v for k, v in g.items() if k not in drop} for g in r["grasps"]]
    }


@pytest.fixture(scope="module")
def bench_local(tmp_path_factory, turned_box_grasps):
    """The tiny bench dataset of ``tests/test_bench_main.py`` (a loose box scene with stored grasps, for the
    oracle row, and a dense one without) and its local ``bench main --json`` report."""
    import contextlib
    import io

    data = write_bench_dataset(tmp_path_factory.mktemp("bench_ray"), turned_box_grasps)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["bench", "main", str(data), *BENCH_ONE_SEED, "--json"]) == 0
    local = json.loads(buf.getvalue())
    made = [g for g in local["grasps"] if g["grasp"]]
    assert made and all(set(g["success"]) == {"protocol", "strict"} for g in made)
    assert {g["row"] for g in made} == {"cadgrasp", "one_stage", "oracle"}  # every row made a grasp to compare
    return data, local


def _bench_run_folder(data: Path, out: Path, *extra: str, capsys) -> dict:
    """``bench main --json --out`` with ``extra``; its report with the records of the run folder (a report
    printed for a run folder leaves them out)."""
    assert main(["bench", "main", str(data), *BENCH_ONE_SEED, "--json", "--out", str(out), *extra]) == 0
    r = json.loads(capsys.readouterr().out)
    r["grasps"] = json.loads((out / "main_grasps.json").read_text())
    assert sorted(p.name for p in (out / "parts" / "main").glob("*.json")) == ["dense_00000.json", "loose_00000.json"]
    return r


class ReversedPickled(SerialExecutor):
    """An executor that runs a job's units here, last scene first, each on a pickled copy of the work (as Ray
    ships it): the bench's executor path without Ray. ``calls`` counts the units run."""

    def __init__(self) -> None:
        self.calls = 0

    def map_unordered(self, fn, items):
        import pickle

        work = pickle.loads(pickle.dumps(fn))
        for it in reversed(items):
            self.calls += 1
            yield it, work(it)


@pytest.mark.slow
def test_bench_main_on_an_executor_reports_the_local_results(bench_local, tmp_path, monkeypatch, capsys):
    import cadgrasp.cli.bench_main as cli

    data, local = bench_local
    ex = ReversedPickled()
    monkeypatch.setattr(cli, "executor_from_args", lambda args: ex)  # `--ray X` gets the executor above
    on_ex = _bench_run_folder(data, tmp_path / "run", "--ray", "x", capsys=capsys)
    assert ex.calls == 2 and _bench_results(on_ex) == _bench_results(local)
    again = _bench_run_folder(data, tmp_path / "run", "--ray", "x", capsys=capsys)  # resumes: nothing to run
    assert ex.calls == 2 and _bench_results(again) == _bench_results(local)
    # bench runtime times the stages in one process: --ray is refused, in one line, before any work
    assert main(["bench", "runtime", str(data), "--ray", "x", "--out", str(tmp_path / "rt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "runs without --ray" in err[0] and not (tmp_path / "rt").exists(), err


@pytest.mark.long
def test_bench_main_on_ray_reports_the_local_results(bench_local, tmp_path, ray_address, capsys):
    data, local = bench_local
    on_ray = _bench_run_folder(data, tmp_path / "run", "--ray", ray_address, capsys=capsys)
    assert _bench_results(on_ray) == _bench_results(local)
