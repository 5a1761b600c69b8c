"""The resumable job runner behind every long data job (generate, render, synth, graspness, ibs).

The unit of work is one scene. A job has a name, a code version (bumped when the same config would give
other outputs) and a config dataclass. Its folder (:class:`DatasetLayout.job_dir`) holds

- ``config.json``: the resolved config (reload it with :func:`cadgrasp.formats.manifest.load_job_config`);
- ``manifest.json``: the config's sha256, and per finished scene its status, the sha256 of every input file
  it read and of every output file it wrote, and its stats.

**The rule for stale outputs (the same for every job): refuse.** If the folder's manifest was written with
another config hash, the job stops before doing anything with an error naming the differing fields; rerun
with the same options to resume, pass ``overwrite=True`` (``--overwrite``) to recompute every scene, or use
a new dataset folder. Within one config, a scene is redone when any of its outputs is missing or changed
or any of its inputs changed (a re-rendered view, new grasps), so derived labels never outlive what they
were made from.

**Growing a set** (``grow=True``, ``--grow``) is the one exception, for a job that declares a ``grows(old, new)``
rule (``synth``: more grasps per object, more rounds): when the new config only grows the folder's one, each
finished scene's outputs are part of what the new config makes of it, so they stay done, their manifest entry
keeps the ``config_sha256`` they were made with, the earlier config is kept under ``earlier_configs``, and the
scenes still to do are made with the new config.

Outputs are written atomically by the format modules before the manifest lists them, so an interrupted job
redoes at most the scenes it was in, and because every random stream is seeded from (seed, scene, ...)
(:mod:`cadgrasp.seeds`) the resumed job writes the bytes an uninterrupted one would have.
Library code reports progress only through the optional ``progress(done, total, note)`` callback.

Each job's ``executor`` argument (:mod:`cadgrasp.data.executor`; ``--ray`` on the command line) runs the
scenes elsewhere (local processes, a Ray cluster) with the same files as a serial run: workers write their
scene's files, this process hashes them and keeps the manifest.
"""

import functools
import hashlib
import subprocess
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import CadGraspError
from cadgrasp.formats.manifest import (
    config_diff,
    config_sha256,
    load_job_manifest,
    new_manifest,
    save_job_config,
    save_job_manifest,
)

if TYPE_CHECKING:
    from cadgrasp.data.executor import Executor

Progress = Callable[[int, int, str], None]
"""``progress(scenes_done, scenes_total, note)``, called once at the start and after every scene (the note
names the scene just done); the CLI passes :func:`cadgrasp.cli._common.progress_bar`."""


@functools.cache
def code_version() -> str:
    """The package version, plus the git revision when run from a checkout (recorded, never hashed)."""
    from cadgrasp.version import __version__

    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
        if rev.returncode == 0 and rev.stdout.strip():
            return f"{__version__}+g{rev.stdout.strip()}"
    except (OSError, subprocess.SubprocessError):
        pass
    return __version__


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class JobRunner:
    """Bookkeeping of one job over a list of scenes: what is done, what to do, and the manifest."""

    def __init__(
        self,
        layout: DatasetLayout,
        job: str,
        job_version: int,
        config: Any,
        scenes: list[str],
        inputs: Callable[[str], Iterable[Path]] | None = None,
        overwrite: bool = False,
        progress: Progress | None = None,
        flush_s: float = 1.0,
        grows: Callable[[dict, dict], bool] | None = None,
        grow: bool = False,
    ) -> None:
        """``grows(old_config, new_config)`` (config dicts as the manifest stores them) is the job's rule for
        configs that only grow a folder's (see the module's docstring); ``grow`` accepts such a config."""
        self.layout, self.job, self.job_version, self.config = layout, job, job_version, config
        self.scenes = list(scenes)
        self._inputs = inputs or (lambda scene: ())
        self._progress = progress
        self._flush_s, self._last_flush = flush_s, 0.0
        self.t0 = time.perf_counter()
        self.manifest_path = layout.manifest(job)
        sha = config_sha256(job, job_version, config)
        fresh = new_manifest(job, job_version, config, code_version())
        if self.manifest_path.is_file() and not overwrite:
            old = load_job_manifest(self.manifest_path, job)
            growth = (
                old["config_sha256"] != sha
                and grows is not None
                and old["job_version"] == job_version
                and grows(old["config"], fresh["config"])
            )
            if old["config_sha256"] != sha and not (grow and growth):
                diff = config_diff(
                    {"job_version": old["job_version"], **old["config"]},
                    {"job_version": job_version, **fresh["config"]},
                )
                hint = (
                    f"; these settings only grow the set: pass --grow to keep its {len(old['scenes'])} finished "
                    "scenes and make the others with them"
                    if growth
                    else ""
                )
                raise CadGraspError(
                    f"{layout.job_dir(job)} holds {job} outputs made with other settings (differing: "
                    f"{', '.join(diff) or 'code version'}){hint}; rerun with the same options to resume, pass "
                    "--overwrite to recompute them, or write to a new dataset folder"
                )
            fresh["scenes"] = old["scenes"]
            earlier = dict(old.get("earlier_configs", {}))
            if old["config_sha256"] != sha:  # grown: the finished scenes name the config they were made with
                earlier[old["config_sha256"]] = {"job_version": old["job_version"], "config": old["config"]}
                for entry in fresh["scenes"].values():
                    entry.setdefault("config_sha256", old["config_sha256"])
            if earlier:
                fresh["earlier_configs"] = earlier
        self.manifest = fresh
        self.manifest_path.parent.mkdir(parents=True, exist_ok=True)
        save_job_config(layout.config(job), job, job_version, config)
        self.todo: list[str] = []
        self.skipped: list[str] = []
        for s in self.scenes:
            (self.skipped if self._is_done(s) else self.todo).append(s)
        self.done_count = len(self.skipped)
        self._report()

    # ----------------------------------------------------------------------------------------------
    def _hashes(self, paths: Iterable[Path]) -> dict[str, str]:
        return {self.layout.relative(p): file_sha256(p) for p in paths}

    def _is_done(self, scene: str) -> bool:
        entry = self.manifest["scenes"].get(scene)
        if entry is None:
            return False
        root = self.layout.root
        for rel, sha in entry["outputs"].items():
            p = root / rel
            if not p.is_file() or file_sha256(p) != sha:
                return False
        return self._hashes(self._inputs(scene)) == entry["inputs"]

    def _report(self, note: str = "") -> None:
        if self._progress:  # None (or False from old callers): no progress
            self._progress(self.done_count, len(self.scenes), note)

    def record(self, scene: str, outputs: Iterable[Path], stats: dict | None = None) -> None:
        """Mark ``scene`` done with the files it wrote (already on disk) and its stats (made with the current
        config: the entry has no ``config_sha256`` of its own)."""
        self.manifest["scenes"][scene] = {
            "status": "done",
            "inputs": self._hashes(self._inputs(scene)),
            "outputs": self._hashes(outputs),
            "stats": stats or {},
        }
        self.done_count += 1
        now = time.perf_counter()
        if now - self._last_flush >= self._flush_s:
            self.flush()
            self._last_flush = now
        self._report(scene)

    def stats(self) -> dict[str, dict]:
        """Stats of the requested scenes that are done (this run or an earlier one)."""
        return {s: self.manifest["scenes"][s]["stats"] for s in self.scenes if s in self.manifest["scenes"]}

    def flush(self) -> None:
        """Write the manifest now (``record`` writes it at most every ``flush_s`` seconds)."""
        self.manifest["scenes"] = dict(sorted(self.manifest["scenes"].items()))
        save_job_manifest(self.manifest_path, self.manifest)

    def finish(self, summary: dict) -> dict:
        """Write the manifest with the job's ``summary``; returns the summary plus this run's counts."""
        self.manifest["summary"] = summary
        self.manifest["written_by"] = code_version()
        self.flush()
        return {
            **summary,
            "scenes_done": len(self.todo),
            "scenes_skipped": len(self.skipped),
            "wall_s": time.perf_counter() - self.t0,
        }

    def run(self, work: Callable[[str], tuple[list[Path], dict]], executor: "Executor | None" = None) -> None:
        """Run ``work(scene) -> (outputs, stats)`` for every scene still to do: in order in this process, or
        on ``executor`` (:mod:`cadgrasp.data.executor`: local processes, Ray; entered here, re-entrantly),
        recording each scene here as it finishes. Only this process writes the manifest: workers write their
        scene's own files and return ``(outputs, stats)``."""
        try:
            if executor is None:
                for s in self.todo:
                    self.record(s, *work(s))
            elif self.todo:
                with executor:
                    for s, (outputs, stats) in executor.map_unordered(work, self.todo):
                        self.record(s, outputs, stats)
        finally:  # an interrupted run keeps every scene it finished
            self.flush()
