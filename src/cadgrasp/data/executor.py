"""Where a job's per-scene work runs: in this process, in a local pool of processes, or on a Ray cluster.

:meth:`cadgrasp.data.jobs.JobRunner.run` hands an executor the work function and the scenes still to do and
records each ``(outputs, stats)`` as it comes back, so whatever the executor, **only the driver writes the
manifest**, in the order scenes finish (it is saved sorted). A work function writes its scene's files itself,
atomically (:mod:`cadgrasp.atomic`), and is a picklable module-level object (a frozen dataclass with
``__call__(scene)``) holding paths and configs only, so it travels to a process or a node cheaply.

Every random stream is seeded per scene (:mod:`cadgrasp.seeds`) and each work function's result depends on
the scene alone, so the files are byte-identical whichever executor ran them and in whichever order.

Ray (an optional extra: ``pip install -e ".[ray]"``; ``docs/cluster.md``):

* ``RayExecutor(None)`` (``--ray``): join the Ray instance this machine already runs (``RAY_ADDRESS``, else
  the latest ``ray start`` here: Ray's ``address="auto"``); when there is none, start a private one with every
  core, on 127.0.0.1 only, and shut it down when the job ends.
* ``RayExecutor("HOST:PORT")`` (``--ray HOST:PORT``, or ``auto``, or ``ray://HOST:10001`` for Ray Client):
  join that cluster.

Workers read and write the dataset folder **by path**: every node must see it at the same path (a shared
file system) and find the same asset cache (``CADGRASP_HOME``).

Failures: a scene whose worker process or node dies is retried by Ray up to ``max_retries`` times (Ray's
task retries: system failures only). An exception raised by the work itself is not retried (the same inputs
would raise it again): the driver cancels the scenes not yet done and raises it, as a local run stops at its
first error. A scene that still lost its worker after every retry is reported by :class:`ScenesLost` once
every other scene has finished and been recorded; rerunning the same command redoes just those scenes.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from cadgrasp.errors import CadGraspError

RAY_INSTALL = 'pip install -e ".[ray]"'
"""The install command the missing-Ray error names."""

THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
"""Thread-count variables set for worker processes, so N workers on N cores do not start N x cores threads."""

Work = Callable[[str], Any]


class ScenesLost(CadGraspError):
    """Scenes whose worker died on every try; every other scene of the job was recorded."""

    def __init__(self, scenes: list[str], tries: int, why: str) -> None:
        self.scenes = scenes
        shown = ", ".join(scenes[:5]) + (f" and {len(scenes) - 5} more" if len(scenes) > 5 else "")
        super().__init__(
            f"{len(scenes)} scene(s) lost their Ray worker on all {tries} tries ({shown}; last: {why}); every "
            "other scene is done and recorded: rerun the same command to redo just these (check the workers' "
            "memory and logs, e.g. `ray logs` on the head node)"
        )


def _threaded_call(fn: Work, item: str, threads: int) -> Any:
    """``fn(item)`` with at most ``threads`` torch threads (the worker-side wrapper of every pool and Ray task)."""
    from cadgrasp.threads import torch_threads

    with torch_threads(threads):
        return fn(item)


class SerialExecutor:
    """Every scene in this process, in order (the default; a local run)."""

    name = "serial"
    workers = 1
    threads = None
    """The process's own torch thread setting."""

    def __enter__(self) -> SerialExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def map_unordered(self, fn: Work, items: Sequence[str]) -> Iterator[tuple[str, Any]]:
        for it in items:
            yield it, fn(it)


PARENT_POLL_S = 1.0
"""How often a pool worker checks that the process that started it is alive [s]."""


def _exit_with_parent(parent: int, poll_s: float = PARENT_POLL_S) -> None:
    """Start a daemon thread that ends this process once ``parent`` is gone. A driver killed outright (SIGKILL, or
    SIGTERM before its handler runs) cannot terminate its pool; without this its workers would go on computing
    scenes whose results nobody records, holding the cores a resumed run needs."""
    import threading
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="cadgrasp-parent-watch", daemon=True).start()


def _pool_init(threads: int, parent: int | None = None) -> None:
    import torch

    if parent is not None:
        _exit_with_parent(parent)
    for k in THREAD_ENV:
        os.environ[k] = str(threads)
    torch.set_num_threads(threads)


def _pool_call(args: tuple[Work, str, int]) -> tuple[str, Any]:
    fn, item, threads = args
    return item, _threaded_call(fn, item, threads)


class ProcessPoolExecutor:
    """``workers`` spawned processes on this machine, one scene each at a time, ``threads`` torch threads each."""

    name = "processes"

    def __init__(self, workers: int, threads: int = 1) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise CadGraspError(f"workers must be an integer >= 1, got {workers!r}")
        self.workers, self.threads = workers, threads

    def __enter__(self) -> ProcessPoolExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def map_unordered(self, fn: Work, items: Sequence[str]) -> Iterator[tuple[str, Any]]:
        import multiprocessing as mp

        if not items:
            return
        ctx = mp.get_context("spawn")  # no forked torch/OpenMP state
        init = (self.threads, os.getpid())
        with ctx.Pool(min(self.workers, len(items)), initializer=_pool_init, initargs=init) as pool:
            yield from pool.imap_unordered(_pool_call, [(fn, it, self.threads) for it in items])


LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
"""Ray reads it once, at import: ``0`` makes every Ray process of this machine use 127.0.0.1 (single machine)."""


def require_ray() -> None:
    """A one-line error naming the extra to install when Ray is missing (checked without importing it)."""
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        raise CadGraspError(
            f"--ray needs Ray, an optional extra of cadgrasp: install it with `{RAY_INSTALL}` "
            '(or `pip install "ray>=2.40"`), or run without --ray'
        )


def import_ray():
    """The ``ray`` module, or the error of :func:`require_ray`."""
    require_ray()
    import ray

    return ray


def _local_ray_running() -> bool:
    """Whether ``address="auto"`` may find an instance: ``RAY_ADDRESS`` or a ``ray start`` of this machine."""
    return bool(os.environ.get("RAY_ADDRESS")) or (Path(tempfile.gettempdir()) / "ray" / "ray_current_cluster").exists()


def _crash_errors(ray) -> tuple[type[BaseException], ...]:
    """Ray's errors for a task whose worker process or node died (not the work's own exceptions)."""
    names = ("WorkerCrashedError", "NodeDiedError", "OutOfMemoryError", "LocalRayletDiedError", "ObjectLostError")
    return tuple(t for n in names if isinstance(t := getattr(ray.exceptions, n, None), type))


class RayExecutor:
    """Scenes as Ray tasks (one CPU and ``threads`` torch threads each) on a local instance or a cluster.

    ``address`` None: join this machine's running instance, else start a private one (``num_cpus`` cores,
    default all; 127.0.0.1 only) for the job. Otherwise a Ray address (``HOST:PORT``, ``auto``,
    ``ray://HOST:PORT``). A process that already called ``ray.init`` keeps its connection (``address`` is
    then not used) and it is not shut down afterwards."""

    name = "ray"

    def __init__(
        self,
        address: str | None = None,
        *,
        num_cpus: int | None = None,
        threads: int = 1,
        max_retries: int = 3,
        max_in_flight: int | None = None,
    ) -> None:
        if max_retries < 0 or threads < 1:
            raise CadGraspError(f"RayExecutor: max_retries must be >= 0 and threads >= 1, got {max_retries}, {threads}")
        self.address, self.num_cpus, self.threads = address or None, num_cpus, threads
        self.max_retries, self.max_in_flight = max_retries, max_in_flight
        self._ray = None
        self._own = False
        self._depth = 0  # re-entrant: a command running two jobs (synth, then graspness) connects once
        self.started = False
        """True when this executor started a private local instance (no running one was found)."""

    # ----------------------------------------------------------------------------------------------
    def __enter__(self) -> RayExecutor:
        if self._depth == 0:
            self._connect()
        self._depth += 1
        return self

    def _connect(self) -> None:
        if self.address is None and "ray" not in sys.modules and not _local_ray_running():
            # a private instance: loopback only (Ray would bind the machine's address), nothing outside needs it
            os.environ.setdefault(LOOPBACK_ENV, "0")
        ray = import_ray()
        self._ray = ray
        if ray.is_initialized():
            return
        env = {"env_vars": {k: str(self.threads) for k in THREAD_ENV}}
        common = {"runtime_env": env, "logging_level": "warning", "log_to_driver": True}
        if self.address is None:
            try:  # a running instance on this machine (RAY_ADDRESS or the latest `ray start`)
                if not _local_ray_running():
                    raise ConnectionError("no Ray instance runs here")
                ray.init(address="auto", **common)
            except ConnectionError:  # none: a private instance for this job
                ray.init(num_cpus=self.num_cpus, include_dashboard=False, **common)
                self.started = True
        else:
            try:
                ray.init(address=self.address, **common)
            except ConnectionError as exc:
                raise CadGraspError(
                    f"--ray {self.address}: no Ray cluster answers there ({' '.join(str(exc).split())[:200]}); "
                    "start its head with `ray start --head` and give the address it prints, or use --ray alone "
                    "for a local instance"
                ) from None
        self._own = True

    def __exit__(self, *exc: object) -> None:
        self._depth -= 1
        if self._depth == 0 and self._own and self._ray is not None:
            self._ray.shutdown()
            self._own = False

    @property
    def workers(self) -> int:
        """CPUs of the cluster now (the number of scenes that can run at once)."""
        return int(self._ray.cluster_resources().get("CPU", 1)) if self._ray else 1

    def map_unordered(self, fn: Work, items: Sequence[str]) -> Iterator[tuple[str, Any]]:
        ray = self._ray
        if self._depth == 0 or ray is None:
            raise CadGraspError("RayExecutor is used inside `with RayExecutor(...) as ex:` (it connects there)")
        if not items:
            return
        task = ray.remote(_threaded_call).options(
            num_cpus=1, max_retries=self.max_retries, retry_exceptions=False, name="cadgrasp-scene"
        )
        crash = _crash_errors(ray)
        fn_ref = ray.put(fn)  # shipped once, not once per scene
        # A bounded queue: an early stop cancels little, and the driver's memory does not grow with the job.
        limit = self.max_in_flight or max(4, 2 * self.workers)
        queue = list(reversed(items))
        pending: dict[Any, str] = {}
        lost: list[str] = []
        why = ""
        try:
            while queue or pending:
                while queue and len(pending) < limit:
                    it = queue.pop()
                    pending[task.remote(fn_ref, it, self.threads)] = it
                done, _ = ray.wait(list(pending), num_returns=1)
                it = pending.pop(done[0])
                try:
                    result = ray.get(done[0])
                except crash as exc:  # Ray already retried it max_retries times
                    lost.append(it)
                    why = type(exc).__name__
                    continue
                except ray.exceptions.RayTaskError as exc:  # the work's own error: re-raise it as itself
                    cause = getattr(exc, "cause", None)
                    if isinstance(cause, BaseException):
                        raise cause from exc
                    raise
                yield it, result
        finally:
            for ref in pending:  # an error or an interrupt: the scenes not started are not needed
                ray.cancel(ref)
        if lost:
            raise ScenesLost(sorted(lost), self.max_retries + 1, why)


Executor = SerialExecutor | ProcessPoolExecutor | RayExecutor


def require_cpu_device(executor: Executor | None, device: str) -> None:
    """Ray tasks ask for one CPU and no GPU (Ray hides the GPUs from them): a CUDA job runs without --ray."""
    if isinstance(executor, RayExecutor) and device != "cpu":
        raise CadGraspError(
            f"--ray with --device {device}: the Ray backend runs each scene on one CPU of a worker (no GPU is "
            "given to its tasks); use --device cpu with --ray, or run on the GPU without --ray"
        )


def make_executor(ray: str | None = None, workers: int = 1, *, threads: int = 1) -> Executor:
    """The executor of a job's flags: ``ray`` None (no ``--ray``): serial, or ``workers`` local processes;
    ``ray`` ``""``/``"local"`` (``--ray``): :class:`RayExecutor` on this machine's instance; otherwise the
    cluster address. Fails at once, before any work, when Ray is asked for and not installed."""
    if ray is None:
        return ProcessPoolExecutor(workers, threads) if workers > 1 else SerialExecutor()
    require_ray()
    return RayExecutor(None if ray in ("", "local") else ray, threads=threads)
