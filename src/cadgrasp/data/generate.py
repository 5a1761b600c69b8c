"""Jobs ``generate-<density>``: many scenes into a dataset folder (resumable, atomic; :mod:`cadgrasp.data.jobs`).

Output ``<root>/<density>_<index:05d>.json`` (one scene file each) and, per density, the job's
``generate-<density>.manifest.json`` and ``generate-<density>.config.json`` at the root. Each density is its
own job with its own config hash, so dense, random and loose scenes share one folder (every later job reads
all of them) and a second run of one density with other settings is refused.

``count`` is not part of the hashed config: scene ``<density>_<k>`` uses the seed
``derive_seed(seed, scene name)`` (:mod:`cadgrasp.seeds`), so it is fixed by (seed, density, k) alone, a
resumed or extended run writes exactly the files an uninterrupted one would, and a larger ``count`` with the
same settings adds scenes ``count_before .. count-1`` and leaves the earlier ones untouched.
"""

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from cadgrasp.configs import LEGACY
from cadgrasp.data.executor import Executor
from cadgrasp.data.jobs import JobRunner, Progress
from cadgrasp.data.layout import GROUP_RE, GROUP_RULE, LEGACY_GENERATE, DatasetLayout, generate_job
from cadgrasp.errors import CadGraspError, ConfigError, FormatError
from cadgrasp.formats import save_scene
from cadgrasp.formats._io import atomic_write_json
from cadgrasp.objects import ObjectSet, get_object_set
from cadgrasp.scenes.generate import DENSITIES, GENERATOR_VERSION, SceneGenConfig, generate_scene
from cadgrasp.seeds import derive_seed

JOB_VERSION = 2
"""2: per-scene seeds from :func:`cadgrasp.seeds.derive_seed` (1 hashed ``SeedSequence([seed, density, k])``)."""


@dataclass(frozen=True)
class GenerateConfig:
    density: str = "dense"
    """One of ``dense``, ``random``, ``loose`` (objects per scene, see ``docs/scenes.md``)."""
    objects: str = "primitives"
    """Object set: ``primitives``, ``random_urdfs``, ``household`` or a folder of meshes (stored as the set's name)."""
    seed: int = 0
    """Run seed; scene ``name`` draws from ``derive_seed(seed, name)``."""
    split: str | None = None
    """Object split the scenes draw from: ``train``, ``test`` or ``all``; None: the object set's default
    (``ObjectSet.default_split``: ``all`` for a folder of the user's meshes, ``train`` for the built-in sets).
    The job's stored config holds the resolved split."""
    generator_version: int = GENERATOR_VERSION
    """Version of the scene generator (:data:`cadgrasp.scenes.generate.GENERATOR_VERSION`)."""
    scene: SceneGenConfig = field(default_factory=SceneGenConfig)
    """Drop-and-settle settings."""
    unit_scale: float | None = field(default=None, metadata={LEGACY: None})
    """Factor from a mesh folder's file units to metres (0.01: centimetres, 0.001: millimetres); None: the files are
    in metres, and a file that looks otherwise is refused with its factor. Only for a folder of meshes."""

    group: str | None = field(default=None, metadata={LEGACY: None})
    """Scene group: its scenes are named ``<group>_<density>_XXXXX`` and made by their own job
    (``generate-<group>-<density>``), so scenes of another object set (or seed) share a dataset folder with the
    others, e.g. ``--objects household --group household``; None: ``<density>_XXXXX``."""

    def __post_init__(self) -> None:
        if self.group is not None and not GROUP_RE.match(str(self.group)):
            raise ConfigError("GenerateConfig", "group", self.group, GROUP_RULE)
        if self.density not in DENSITIES:
            raise ConfigError("GenerateConfig", "density", self.density, f"use one of {list(DENSITIES)}")
        if self.split not in (None, "train", "test", "all"):
            raise ConfigError("GenerateConfig", "split", self.split, "use train, test or all")
        if self.unit_scale is not None and not (
            isinstance(self.unit_scale, (int, float)) and 1e-6 <= self.unit_scale <= 1e3
        ):
            raise ConfigError("GenerateConfig", "unit_scale", self.unit_scale, "use e.g. 0.01 (cm) or 0.001 (mm)")


@dataclass(frozen=True)
class GenerateWork:
    """One scene of a generate job: ``work(name) -> ([scene file], stats)`` (picklable, for any executor)."""

    root: Path
    object_set: ObjectSet
    config: GenerateConfig

    def __call__(self, name: str) -> tuple[list[Path], dict]:
        c = self.config
        sc = generate_scene(self.object_set, c.density, scene_seed(c.seed, name), c.split, name=name, config=c.scene)
        if c.group is not None:
            sc.meta["group"] = c.group
        path = DatasetLayout(self.root).scene(name)
        save_scene(sc, path)
        return [path], {"objects": len(sc.objects), "object_ids": list(sc.meta["object_ids"])}


def scene_name(density: str, index: int, group: str | None = None) -> str:
    return f"{density}_{index:05d}" if group is None else f"{group}_{density}_{index:05d}"


def scene_seed(seed: int, name: str) -> int:
    return derive_seed(seed, name)


def generate_scenes(
    out: str | Path,
    density: str,
    objects: str,
    count: int,
    seed: int = 0,
    split: str | None = None,
    config: SceneGenConfig | None = None,
    progress: Progress | None = None,
    overwrite: bool = False,
    prepare_progress: Callable[[int, int, str], None] | None = None,
    executor: Executor | None = None,
    unit_scale: float | None = None,
    group: str | None = None,
) -> dict:
    """Generate scenes 0..count-1 (skipping complete ones already there); returns the job summary. A folder of
    meshes is checked and prepared whole first (``prepare_progress(n_done, n_total, note)`` per mesh), and its
    per-object metadata written to ``<out>/objects.json``; every file is checked before the set's size is (a bad
    file is named as such, not reported as too few objects). ``unit_scale``: the mesh folder's file units in metres
    (``GenerateConfig.unit_scale``). ``group``: the scene group (``GenerateConfig.group``). ``executor``
    (:mod:`cadgrasp.data.executor`) runs the scenes elsewhere (Ray)
    with the same files; the meshes are prepared here, before."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise CadGraspError(f"--count must be an integer >= 1, got {count!r}")
    GenerateConfig(
        density, objects, seed, split, unit_scale=unit_scale, group=group
    )  # a bad request fails before any file is read
    object_set = get_object_set(objects, unit_scale=unit_scale)
    split = object_set.resolve_split(split)
    if hasattr(object_set, "check"):  # user meshes: every file's checks before the set's size is judged
        object_set.check(object_set.ids(split))
    pool = object_set.require(split, DENSITIES["dense" if density == "random" else density][0], density)
    metas = None
    if hasattr(object_set, "prepare"):  # user meshes: every decomposition before the first scene
        metas = object_set.prepare(pool, progress=prepare_progress)
    scene_cfg = config or SceneGenConfig()
    cfg = GenerateConfig(density, object_set.name, seed, split, scene=scene_cfg, unit_scale=unit_scale, group=group)
    layout = DatasetLayout(Path(out))
    if layout.manifest(LEGACY_GENERATE).is_file():
        raise FormatError(
            f"{layout.manifest(LEGACY_GENERATE)} is the single generate manifest of an older cadgrasp; migrate the "
            f"folder to per-density generate jobs with `python -m cadgrasp.data.migrate {layout.root}`"
        )
    layout.root.mkdir(parents=True, exist_ok=True)
    names = [scene_name(density, k, group) for k in range(count)]
    job = generate_job(density, group)
    runner = JobRunner(layout, job, JOB_VERSION, cfg, names, overwrite=overwrite, progress=progress)
    if metas is not None:
        atomic_write_json(layout.root / "objects.json", {**object_set.report_header(), "objects": metas})

    runner.run(GenerateWork(layout.root, object_set, cfg), executor)
    every = {s: e["stats"] for s, e in runner.manifest["scenes"].items()}  # an extended set counts whole
    counts = [v["objects"] for v in every.values()]
    summary = {
        "n_scenes": len(every),
        "object_count_histogram": {str(c): counts.count(c) for c in sorted(set(counts))},
    }
    s = runner.finish(summary)
    return {**s, "out": str(layout.root), "generated": s["scenes_done"], "skipped": s["scenes_skipped"]}
