"""The dataset folder: the one place that knows its folder and file names (see ``docs/formats.md``).

::

    <root>/
      <scene>.json                  scene files (cadgrasp.scene)            jobs generate-[<group>-]<density>
      generate-<density>.manifest.json, generate-<density>.config.json
                                    one generate job per density (dense, random, loose) in one folder, and one
                                    per density of each scene group (generate-<group>-<density>: scenes
                                    <group>_<density>_XXXXX, e.g. of another object set)
      grasps/<scene>.npz            validated grasps (cadgrasp.grasps; .json accepted for hand-made ones)
      grasps/manifest.json, config.json                                     job synth
      views/<scene>/view_XXXX.npz   rendered depth views (cadgrasp.view)
      views/manifest.json, config.json                                      job render
      graspness/<scene>/view_XXXX.npz  graspness labels (cadgrasp.graspness), one per view file
      graspness/manifest.json, config.json                                  job graspness
      ibs/<scene>.npz               sparse IBS labels of every grasp (cadgrasp.ibs_set)
      ibs/manifest.json, config.json                                        job ibs
      attempts/<scene>.npz          stage-2 particles of its ground-truth IBS, simulated (the critic's data)
      attempts/manifest.json, config.json                                   job attempts

A dataset holds the grasps of one hand (the hand is stored in each grasp file and in synth's config).
"""

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from cadgrasp.errors import CadGraspError

if TYPE_CHECKING:
    from cadgrasp.structures import GraspSet

MANIFEST = "manifest.json"
CONFIG = "config.json"
DENSITY_NAMES = ("dense", "random", "loose")
"""The scene densities (the keys of :data:`cadgrasp.scenes.generate.DENSITIES`, repeated here so that the
layout imports no simulator; a test checks they agree)."""
GENERATE_JOBS = {f"generate-{d}": d for d in DENSITY_NAMES}
"""Generate job name -> density. Each density is its own resumable job in the dataset folder (its own
config hash), so loose, random and dense scenes share one folder; scene names carry the density."""
_GROUP = r"[a-z][a-z0-9]{0,31}"
GROUP_RE = re.compile(f"^{_GROUP}$")
"""A scene group's name (``GenerateConfig.group``): :data:`GROUP_RULE`."""
GROUP_RULE = "use lower-case letters and digits, starting with a letter"
_GENERATE_RE = re.compile(f"^generate-(?:(?P<group>{_GROUP})-)?(?P<density>" + "|".join(DENSITY_NAMES) + ")$")
_GENERATE_FILE_RE = re.compile(r"^(?P<job>generate-[a-z0-9-]+)\.(?:manifest|config)\.json$")
LEGACY_GENERATE = "generate"
"""The single generate job of folders made before per-density jobs (root ``manifest.json``); refused with
the migration command (:mod:`cadgrasp.data.migrate`)."""
OBJECTS_REPORT = "objects.json"
"""Per-object metadata of a folder of the user's meshes, written by generate at the root."""
RESERVED = frozenset(
    {MANIFEST, CONFIG, OBJECTS_REPORT}
    | {f"{job}.{MANIFEST}" for job in GENERATE_JOBS}
    | {f"{job}.{CONFIG}" for job in GENERATE_JOBS}
)
"""File names at the root that are not scenes (with the generate jobs of scene groups: :func:`is_reserved`)."""


def is_generate_job(job: str) -> bool:
    """``generate-<density>`` or ``generate-<group>-<density>``."""
    return _GENERATE_RE.match(job) is not None


def is_reserved(filename: str) -> bool:
    """Whether a file name at a dataset's root is a job's manifest or config, not a scene."""
    if filename in RESERVED:
        return True
    m = _GENERATE_FILE_RE.match(filename)
    return m is not None and is_generate_job(m.group("job"))


JOB_DIRS = {
    LEGACY_GENERATE: "",
    **{job: "" for job in GENERATE_JOBS},
    "synth": "grasps",
    "render": "views",
    "graspness": "graspness",
    "ibs": "ibs",
    "attempts": "attempts",
}
"""Each job's output folder, relative to the root; its manifest and config live there (the generate jobs,
at the root, prefix theirs with the job name)."""


def generate_job(density: str, group: str | None = None) -> str:
    """The generate job of one density (``generate-dense``, ...), or of one density of a scene group
    (``generate-household-dense``)."""
    if density not in DENSITY_NAMES:
        raise CadGraspError(f"unknown density {density!r}; densities: {', '.join(DENSITY_NAMES)}")
    if group is not None and not GROUP_RE.match(group):
        raise CadGraspError(f"scene group {group!r}: {GROUP_RULE}")
    return f"generate-{density}" if group is None else f"generate-{group}-{density}"


_VIEW = re.compile(r"^view_(\d{4,})\.npz$")


@dataclass(frozen=True)
class DatasetLayout:
    """Paths of one dataset folder. Pure path arithmetic, except the ``find_``/``list_`` methods that look."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    # scenes ---------------------------------------------------------------------------------------
    def scene(self, scene: str) -> Path:
        return self.root / f"{scene}.json"

    def scene_files(self) -> list[Path]:
        """Every scene file, sorted; a clear error when there is none."""
        files = sorted(p for p in self.root.glob("*.json") if not is_reserved(p.name))
        if not files:
            raise CadGraspError(
                f"{self.root} holds no scene files (<scene>.json); generate some with `cadgrasp scenes generate`"
            )
        return files

    def scene_names(self) -> list[str]:
        return [p.stem for p in self.scene_files()]

    # grasps ---------------------------------------------------------------------------------------
    @property
    def grasps_dir(self) -> Path:
        return self.root / JOB_DIRS["synth"]

    def grasps(self, scene: str) -> Path:
        """Where synthesis writes a scene's grasps."""
        return self.grasps_dir / f"{scene}.npz"

    def find_grasps(self, scene: str) -> Path | None:
        """The scene's grasp file (``.npz``, else a hand-written ``.json``), or None."""
        for p in (self.grasps(scene), self.grasps_dir / f"{scene}.json"):
            if p.is_file():
                return p
        return None

    def stored_grasps(self, scenes: list[str] | None = None) -> Iterator[tuple[str, "GraspSet"]]:
        """``(scene, GraspSet)`` of every scene (of ``scenes``, default all) whose grasp file holds grasps."""
        from cadgrasp.formats import load_grasps

        for name in self.scene_names() if scenes is None else scenes:
            gf = self.find_grasps(name)
            if gf is None:
                continue
            g = load_grasps(gf)
            if len(g):
                yield name, g

    # views ----------------------------------------------------------------------------------------
    @property
    def views_dir(self) -> Path:
        return self.root / JOB_DIRS["render"]

    @staticmethod
    def view_name(index: int) -> str:
        return f"view_{index:04d}.npz"

    @staticmethod
    def view_index(path: Path) -> int:
        """The view index in a view (or graspness) file name ``view_XXXX.npz``."""
        m = _VIEW.match(Path(path).name)
        if m is None:
            raise CadGraspError(f"{path}: not a view file name (expected view_XXXX.npz)")
        return int(m.group(1))

    def view(self, scene: str, index: int) -> Path:
        return self.views_dir / scene / self.view_name(index)

    def list_views(self, scene: str) -> list[Path]:
        """The scene's view files, by view index."""
        d = self.views_dir / scene
        return sorted((p for p in d.glob("view_*.npz") if _VIEW.match(p.name)), key=self.view_index)

    # labels ---------------------------------------------------------------------------------------
    @property
    def graspness_dir(self) -> Path:
        return self.root / JOB_DIRS["graspness"]

    def graspness(self, scene: str, index: int) -> Path:
        return self.graspness_dir / scene / self.view_name(index)

    @property
    def ibs_dir(self) -> Path:
        return self.root / JOB_DIRS["ibs"]

    def ibs(self, scene: str) -> Path:
        return self.ibs_dir / f"{scene}.npz"

    def list_ibs(self) -> list[Path]:
        return sorted(self.ibs_dir.glob("*.npz"))

    # jobs -----------------------------------------------------------------------------------------
    @property
    def attempts_dir(self) -> Path:
        return self.root / JOB_DIRS["attempts"]

    def attempts(self, scene: str) -> Path:
        return self.attempts_dir / f"{scene}.npz"

    def job_dir(self, job: str) -> Path:
        if is_generate_job(job):
            return self.root
        if job not in JOB_DIRS:
            raise CadGraspError(f"unknown job {job!r}; jobs: {', '.join(JOB_DIRS)}")
        return self.root / JOB_DIRS[job]

    def manifest(self, job: str) -> Path:
        return self.job_dir(job) / (f"{job}.{MANIFEST}" if is_generate_job(job) else MANIFEST)

    def config(self, job: str) -> Path:
        return self.job_dir(job) / (f"{job}.{CONFIG}" if is_generate_job(job) else CONFIG)

    def generate_jobs(self) -> list[str]:
        """The generate jobs whose manifest is in the folder: the densities' (in :data:`DENSITY_NAMES` order), then
        the scene groups' (sorted)."""
        grouped = sorted(
            m.group("job")
            for p in self.root.glob("generate-*-*.manifest.json")
            if (m := _GENERATE_FILE_RE.match(p.name))
            and is_generate_job(m.group("job"))
            and m.group("job") not in GENERATE_JOBS
        )
        return [job for job in GENERATE_JOBS if self.manifest(job).is_file()] + grouped

    def relative(self, path: Path) -> str:
        """``path`` relative to the root, with forward slashes (as manifests store it)."""
        return Path(path).relative_to(self.root).as_posix()
