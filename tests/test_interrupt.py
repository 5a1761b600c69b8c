"""A job's worker processes stop with their driver: SIGTERM unwinds it like Ctrl-C, and a driver killed outright
leaves no worker computing scenes nobody records."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

DRIVER = textwrap.dedent(
    """
    import os, sys, time
    from cadgrasp.data.executor import ProcessPoolExecutor


    def work(item):
        Path = __import__("pathlib").Path
        (Path(sys.argv[1]) / (item + ".pid")).write_text(str(os.getpid()))
        time.sleep(120)
        return item


    if __name__ == "__main__":
        from cadgrasp.cli.main import Terminated, terminate_as_interrupt

        terminate_as_interrupt()
        try:
            with ProcessPoolExecutor(2) as ex:
                for _ in ex.map_unordered(work, ["a", "b"]):
                    pass
        except Terminated:
            sys.exit(7)  # the handler ran and the pool's `with` unwound
    """
)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")  # a zombie nobody reaped has stopped all the same


def _start(tmp_path: Path) -> tuple[subprocess.Popen, list[int]]:
    script = tmp_path / "driver.py"
    script.write_text(DRIVER)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path)], env=env, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(tmp_path.glob("*.pid"))) < 2:
        assert proc.poll() is None, "the driver died before its workers started"
        time.sleep(0.2)
    pids = [int(p.read_text()) for p in tmp_path.glob("*.pid")]
    assert len(pids) == 2, "the workers did not start within 120 s"
    return proc, pids


def _gone_within(pids: list[int], seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not any(_alive(p) for p in pids):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads process states from /proc (Linux)")
def test_sigterm_unwinds_the_driver_and_stops_its_workers(tmp_path):
    proc, pids = _start(tmp_path)
    try:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 7
        assert _gone_within(pids, 10)
    finally:
        for p in pids:
            if _alive(p):
                os.kill(p, signal.SIGKILL)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads process states from /proc (Linux)")
def test_workers_exit_when_their_driver_is_killed(tmp_path):
    proc, pids = _start(tmp_path)
    try:
        proc.kill()  # SIGKILL: no handler, no cleanup in the driver
        proc.wait(timeout=30)
        assert _gone_within(pids, 10), "the workers outlived their driver"
    finally:
        for p in pids:
            if _alive(p):
                os.kill(p, signal.SIGKILL)
