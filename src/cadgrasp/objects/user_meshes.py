"""User meshes: a folder of ``.obj`` / ``.stl`` / ``.ply`` / ``.glb`` (or self-contained ``.gltf``) files, one object
per file (see ``docs/scenes.md``).

:meth:`UserMeshSet.prepare` checks and prepares every mesh up front, with per-mesh progress, before any scene is
generated (:meth:`UserMeshSet.asset` prepares one mesh on demand if that was skipped):

1. **Check** every file (all of them, then one error listing every problem): empty, truncated (an OBJ cut in
   its face section, a binary STL or PLY shorter than its declared counts), no faces, NaN vertices, flat,
   units (the longest side decides: up to 1 -> metres; 1-50 -> centimetres, scale 0.01; 50-5000 ->
   millimetres, scale 0.001; refused with that factor unless :attr:`PrepareConfig.unit_scale` says so).
2. **Open surfaces** (edges not shared by two faces after welding seams) are repaired, never replaced by a hull:
   small holes (a loop of boundary edges smaller than a quarter of the object, :mod:`cadgrasp.objects.mesh_repair`)
   are filled, and the mesh goes on as a closed one; a mesh with openings of its shape (a bowl or a mug modelled as
   one sheet) or a boundary that is no set of simple loops is remeshed watertight by CoACD's manifold
   preprocessing (``remesh_resolution``; a sheet becomes a thin shell round it, so a bowl keeps its cavity) and
   decomposed (``method`` ``coacd_remeshed``).
3. **Convex parts**, bounded in cost: a closed mesh with volume / hull volume >= ``convex_ratio`` (0.9) is its
   hull (one part); otherwise CoACD (``pip install 'cadgrasp[meshes]'``) with at most ``max_parts`` (16)
   parts in a child process stopped after ``time_budget_s`` (120 s); when it is over budget, crashes or is
   not installed, the object falls back to its convex hull and the metadata says why (for an open mesh, with a
   warning that its cavity is lost).
4. **Cache** by content: ``<cache>/objects/user/<sha256 of the file>/`` (``cadgrasp.paths.cache_root()``,
   ``$CADGRASP_HOME``) holds ``parts.obj`` (in the file's units) and ``meta.json``; never the user's folder.
   A second prepare of the same content with the same settings is a cache hit, whatever the file's name.

Scene files refer to a prepared object as ``{"set": "user", "id": <stem>, "sha256": <hash>}``, not by path.
"""

import hashlib
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cadgrasp.errors import CadGraspError, ConfigError, FormatError, UnknownNameError
from cadgrasp.formats._io import atomic_write_json
from cadgrasp.formats.meshes import (
    boundary_edges,
    convex_hull,
    ends_mid_line,
    mesh_volume,
    read_mesh,
    write_obj,
)
from cadgrasp.formats.scene import USER_SET
from cadgrasp.objects.base import ObjectSet
from cadgrasp.objects.mesh_repair import fill_small_holes
from cadgrasp.paths import cache_root
from cadgrasp.structures import MeshAsset

SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf")
PREPARE_VERSION = 2
"""2: open meshes are repaired (holes filled, or remeshed) and decomposed; 1 used their convex hull."""
MAX_LONGEST_M = 1.0
MIN_LONGEST_M = 0.01
UNIT_RANGES = ((1.0, 1.0, "metres"), (50.0, 0.01, "centimetres"), (5000.0, 0.001, "millimetres"))
"""(largest longest side in file units, factor to metres, unit name), smallest first."""

Progress = Callable[[int, int, str], None]
"""``progress(n_done, n_total, note)``, called once before the first mesh and after every mesh."""


@dataclass(frozen=True)
class PrepareConfig:
    """How user meshes become convex parts; the decomposition settings are part of the cache key."""

    convex_ratio: float = 0.9
    """A closed mesh with volume / convex-hull volume at or above this is used as its hull (one part)."""
    max_parts: int = 16
    """At most this many convex parts per object (CoACD merges down to it)."""
    time_budget_s: float = 120.0
    """Wall-clock limit of one CoACD run [s], child start included; over it the object becomes its hull."""
    threshold: float = 0.05
    """CoACD's concavity threshold (smaller: more, tighter parts)."""
    remesh_resolution: int = 50
    """Voxel resolution of CoACD's watertight remesh of an open mesh across its longest side (20-100; a sheet
    becomes a shell about one voxel thick)."""
    unit_scale: float | None = None
    """Factor from file units to metres for every mesh of the folder (0.01 for centimetres, 0.001 for
    millimetres); None: files must be in metres, and a file that looks otherwise is refused with its factor."""

    def __post_init__(self) -> None:
        if not 0.0 < self.convex_ratio <= 1.0:
            raise ConfigError("PrepareConfig", "convex_ratio", self.convex_ratio, "use a ratio in (0, 1]")
        if isinstance(self.max_parts, bool) or not isinstance(self.max_parts, int) or self.max_parts < 1:
            raise ConfigError("PrepareConfig", "max_parts", self.max_parts, "use an integer >= 1")
        if not self.time_budget_s > 0:
            raise ConfigError("PrepareConfig", "time_budget_s", self.time_budget_s, "use a positive number of seconds")
        if (
            isinstance(self.remesh_resolution, bool)
            or not isinstance(self.remesh_resolution, int)
            or not (20 <= self.remesh_resolution <= 200)
        ):
            raise ConfigError("PrepareConfig", "remesh_resolution", self.remesh_resolution, "use an integer in 20-200")
        if not 0.0 < self.threshold < 1.0:
            raise ConfigError("PrepareConfig", "threshold", self.threshold, "use a value in (0, 1), e.g. 0.05")
        if self.unit_scale is not None and not 1e-6 <= self.unit_scale <= 1e3:
            raise ConfigError("PrepareConfig", "unit_scale", self.unit_scale, "use e.g. 0.01 (cm) or 0.001 (mm)")

    def cache_key(self) -> dict:
        """The settings the cached parts depend on (units are applied later, as the asset's ``base_scale``)."""
        return {k: v for k, v in asdict(self).items() if k != "unit_scale"} | {"version": PREPARE_VERSION}


def prepared_dir(sha256: str) -> Path:
    """Cache folder of a prepared user mesh: ``<cache>/objects/user/<sha256>``."""
    return cache_root() / "objects" / USER_SET / sha256


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def infer_unit_scale(longest: float) -> tuple[float, str] | None:
    """(factor to metres, unit name) that a mesh's longest side in file units suggests; None when none fits."""
    if longest < MIN_LONGEST_M:
        return None
    for top, factor, unit in UNIT_RANGES:
        if longest <= top:
            return factor, unit
    return None


@dataclass
class CheckedMesh:
    """A mesh file that passed the checks: its geometry in file units and what the checks found."""

    path: Path
    sha256: str
    V: np.ndarray
    """(n, 3) vertices, file units."""
    F: np.ndarray
    """(m, 3) triangles."""
    unit_scale: float
    open_edges: int
    warnings: list[str]


def check_mesh(path: Path, sha256: str, unit_scale: float | None = None) -> CheckedMesh:
    """Read and check one mesh file; a ``FormatError`` names the problem and the fix."""
    V, F = read_mesh(path)
    if len(F) < 4:
        raise FormatError(f"{path}: {len(F)} faces; a solid object needs at least 4")
    open_edges = boundary_edges(V, F)
    warnings = []
    if open_edges:
        if path.suffix.lower() == ".obj" and ends_mid_line(path):
            raise FormatError(
                f"{path}: truncated: the surface is open ({open_edges} boundary edges) and the last line has no "
                "newline, so the file was cut in its face section; export or download it again"
            )
        warnings.append(
            f"open surface ({open_edges} boundary edges, not watertight): repaired before decomposition (small "
            "holes filled, openings remeshed watertight)"
        )
    longest = float(np.ptp(V, axis=0).max())
    if unit_scale is None:
        guess = infer_unit_scale(longest)
        if guess is None:
            raise FormatError(
                f"{path}: longest side {longest:.3g} file units fits no unit (metres: 0.01-1, centimetres: 1-50, "
                "millimetres: 50-5000); re-export it in metres"
            )
        factor, unit = guess
        if factor != 1.0:
            raise FormatError(
                f"{path}: longest side {longest:.3g} file units looks like {unit}; meshes are read in metres: scale "
                f"it by {factor} (re-export in metres, or pass `--unit-scale {factor}`, "
                f"PrepareConfig(unit_scale={factor}))"
            )
        unit_scale = 1.0
    size = longest * unit_scale
    if not MIN_LONGEST_M <= size <= MAX_LONGEST_M:
        raise FormatError(
            f"{path}: longest side {size:.3g} m at unit scale {unit_scale} is outside the graspable "
            f"{MIN_LONGEST_M}-{MAX_LONGEST_M} m; check the unit scale"
        )
    return CheckedMesh(path, sha256, V, F, float(unit_scale), open_edges, warnings)


def _decompose(
    V: np.ndarray, F: np.ndarray, cfg: PrepareConfig, remesh: bool = False
) -> tuple[list | None, str | None]:
    """CoACD parts, or None and the reason it fell back (not installed, over budget, crashed, failed); ``remesh``:
    CoACD remeshes the surface watertight first (its manifold preprocessing at ``cfg.remesh_resolution``)."""
    import importlib.util

    if importlib.util.find_spec("coacd") is None:
        return None, "CoACD is not installed (`pip install 'cadgrasp[meshes]'`)"
    with tempfile.TemporaryDirectory(prefix="cadgrasp_coacd_") as tmp:
        src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(
            src,
            V=V,
            F=F,
            threshold=cfg.threshold,
            max_parts=cfg.max_parts,
            seed=0,
            preprocess_mode="on" if remesh else "auto",
            preprocess_resolution=cfg.remesh_resolution,
        )
        cmd = [sys.executable, "-m", "cadgrasp.objects._coacd_worker", str(src), str(dst)]
        try:
            run = subprocess.run(cmd, capture_output=True, text=True, timeout=cfg.time_budget_s)
        except subprocess.TimeoutExpired:
            return None, f"CoACD exceeded the time budget of {cfg.time_budget_s:g} s"
        if run.returncode != 0 or not dst.is_file():
            tail = (run.stderr.strip().splitlines() or [f"exit status {run.returncode}"])[-1]
            return None, f"CoACD failed or crashed ({tail}); is the mesh a manifold surface?"
        z = np.load(dst)
        return [(z[f"V{k}"], z[f"F{k}"]) for k in range(int(z["n"]))], None


def prepare_checked(m: CheckedMesh, cfg: PrepareConfig) -> dict:
    """Convex parts of a checked mesh into its cache folder; returns the metadata (also ``meta.json``)."""
    t0 = time.perf_counter()
    warnings = list(m.warnings)
    ratio = None
    reason = None
    V, F = m.V, m.F
    repair = None
    closed = m.open_edges == 0
    if not closed:
        fill = fill_small_holes(m.V, m.F)
        repair = {"holes_filled": fill.filled, "openings": fill.left_open, "remeshed": False}
        if fill.simple and fill.left_open == 0:
            V, F, closed = fill.V, fill.F, True
        else:
            repair["remeshed"] = True
    hull = convex_hull(V)
    if closed:
        hull_vol = abs(mesh_volume(*hull))
        ratio = abs(mesh_volume(V, F)) / hull_vol if hull_vol > 0 else 0.0
    if closed and ratio >= cfg.convex_ratio:
        method, parts = "whole", [hull]
    else:
        found, reason = _decompose(V, F, cfg, remesh=not closed)
        found = [p for p in found or [] if len(p[1]) >= 4]
        if found:
            method, parts = ("coacd" if closed else "coacd_remeshed"), found[: cfg.max_parts]
        else:
            reason = reason or "CoACD returned no usable part"
            method, parts = "hull_fallback", [hull]
            lost = "" if closed else " (its openings and cavities are lost)"
            warnings.append(f"{reason}: simulated as its convex hull{lost}")
    out = prepared_dir(m.sha256)
    write_obj(out / "parts.obj", parts)
    extent = (np.ptp(m.V, axis=0) * m.unit_scale).tolist()
    meta = {
        "format": "cadgrasp.prepared_object",
        "version": PREPARE_VERSION,
        "sha256": m.sha256,
        "source": m.path.name,
        "method": method,
        "parts": len(parts),
        "hull_ratio": ratio,
        "watertight": m.open_edges == 0,
        "boundary_edges": m.open_edges,
        "repair": repair,
        "unit_scale": m.unit_scale,
        "extent_m": extent,
        "fallback_reason": reason if method == "hull_fallback" else None,
        "prepare_s": round(time.perf_counter() - t0, 3),
        "warnings": warnings,
        "settings": cfg.cache_key(),
    }
    atomic_write_json(out / "meta.json", meta)
    return meta


def cached_meta(sha256: str, cfg: PrepareConfig | None = None) -> dict | None:
    """The metadata of a prepared mesh in the cache (None if absent, unreadable, or made with other settings)."""
    d = prepared_dir(sha256)
    try:
        meta = json.loads((d / "meta.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or meta.get("version") != PREPARE_VERSION or not (d / "parts.obj").is_file():
        return None
    if cfg is not None and meta.get("settings") != cfg.cache_key():
        return None
    return meta


class UserMeshSet(ObjectSet):
    """A folder of meshes, one object per file (id: the file stem). Every mesh is used unless a split is asked
    for (``default_split = "all"``); splits follow each file's content hash (:mod:`cadgrasp.objects.base`)."""

    default_split = "all"

    def __init__(self, folder: str | Path, config: PrepareConfig | None = None) -> None:
        self.folder = Path(folder).expanduser().resolve()
        if not self.folder.is_dir():
            raise CadGraspError(f"object folder {self.folder} does not exist")
        self.name = self.folder.name
        self.config = config or PrepareConfig()
        files = [p for p in sorted(self.folder.iterdir()) if p.is_file() and p.suffix.lower() in SUFFIXES]
        self.files: dict[str, Path] = {}
        for p in files:
            if p.stem in self.files:
                raise CadGraspError(
                    f"object folder {self.folder}: {self.files[p.stem].name} and {p.name} have the same id "
                    f"{p.stem!r}; rename one"
                )
            self.files[p.stem] = p
        if not self.files:
            raise CadGraspError(f"object folder {self.folder} has no {'/'.join(SUFFIXES)} meshes")
        self._sha: dict[str, str] = {}
        self._meta: dict[str, dict] = {}
        self._checked: dict[str, CheckedMesh] = {}
        """Meshes ``check`` read and passed that ``prepare`` has not prepared yet (each file is read once)."""

    def all_ids(self) -> list[str]:
        return sorted(self.files)

    def sha256(self, object_id: str) -> str:
        if object_id not in self._sha:
            self._sha[object_id] = file_sha256(self._file(object_id))
        return self._sha[object_id]

    def split_key(self, object_id: str) -> str:
        return f"sha256:{self.sha256(object_id)}"

    def _file(self, object_id: str) -> Path:
        src = self.files.get(object_id)
        if src is None:
            raise UnknownNameError(f"mesh in {self.folder}", object_id, self.all_ids())
        return src

    def check(self, ids: list[str] | None = None) -> dict[str, CheckedMesh]:
        """Check every mesh not prepared yet (read, units, size), raising one error listing every bad file; returns
        the checked meshes still to prepare (the cached ones are loaded). Nothing is prepared."""
        ids = self.all_ids() if ids is None else ids
        checked, problems = {}, []
        for oid in ids:
            sha = self.sha256(oid)
            meta = cached_meta(sha, self.config)
            if meta is not None and self._unit_ok(meta):
                self._meta[oid] = meta
                continue
            if oid in self._checked:
                checked[oid] = self._checked[oid]
                continue
            try:
                checked[oid] = check_mesh(self._file(oid), sha, self.config.unit_scale)
            except FormatError as exc:
                problems.append(str(exc))
        if problems:
            raise FormatError(
                f"{len(problems)} of {len(ids)} meshes in {self.folder} cannot be used (nothing was prepared):\n  "
                + "\n  ".join(problems)
                + "\nFix or remove these files, then run again."
            )
        self._checked.update(checked)
        return checked

    def prepare(self, ids: list[str] | None = None, progress: Progress | None = None) -> dict[str, dict]:
        """Check every mesh (``check``: one error listing every bad file), then prepare the ones not cached,
        reporting ``progress(n_done, n_total, note)`` per mesh; returns ``{object id: metadata}``."""
        ids = self.all_ids() if ids is None else ids
        checked = self.check(ids)
        n = len(ids)
        done = n - len(checked)
        if progress:
            progress(done, n, f"{done} cached, {len(checked)} to prepare")
        for oid, m in checked.items():
            meta = prepare_checked(m, self.config)
            self._meta[oid] = meta
            del self._checked[oid]
            done += 1
            if progress:
                progress(done, n, f"{oid}: {meta['method']}, {meta['parts']} part(s), {meta['prepare_s']:.1f} s")
        return {oid: self._meta[oid] | {"object_id": oid} for oid in ids}

    def _unit_ok(self, meta: dict) -> bool:
        """A cached mesh still needs its unit check when the folder's unit scale differs from the one recorded."""
        return meta.get("unit_scale") == (1.0 if self.config.unit_scale is None else self.config.unit_scale)

    def metadata(self, object_id: str) -> dict:
        """Per-object preparation metadata (parts, method, hull ratio, unit scale, warnings), preparing it if
        needed: what a synthesis coverage report joins on (by object id or sha256)."""
        if object_id not in self._meta:
            self.prepare([object_id])
        return self._meta[object_id] | {"object_id": object_id}

    def report_header(self) -> dict:
        return {"format": "cadgrasp.object_set", "version": 1, "set": USER_SET, "name": self.name}

    def report(self) -> dict:
        """``cadgrasp.object_set`` report of every object of the folder (prepares what is not cached): the
        ``objects`` map, keyed by object id, holds each object's :meth:`metadata`."""
        return {**self.report_header(), "objects": self.prepare()}

    def asset(self, object_id: str) -> MeshAsset:
        meta = self.metadata(object_id)
        sha = meta["sha256"]
        return MeshAsset(
            files=(str(prepared_dir(sha) / "parts.obj"),),
            asset_id=f"{USER_SET}/{object_id}",
            split_groups=True,
            base_scale=float(meta["unit_scale"]),
            sha256=sha,
        )


def prepared_asset(asset: MeshAsset) -> MeshAsset:
    """A user-mesh reference (``sha256``, no files) resolved to its prepared parts in the cache."""
    oid = (asset.asset_id or "?/?").split("/", 1)[-1]
    d = prepared_dir(asset.sha256 or "")
    if cached_meta(asset.sha256 or "") is None:
        raise FormatError(
            f"user object {oid!r} (sha256 {(asset.sha256 or '')[:12]}...) is not prepared in the cache {d.parent}; "
            f"prepare its mesh folder again: `cadgrasp scenes generate --objects <mesh folder> ...` prepares every "
            f"mesh first, or in Python `UserMeshSet('<mesh folder>').prepare()` (CADGRASP_HOME selects the cache)"
        )
    return MeshAsset(
        (str(d / "parts.obj"),),
        asset.asset_id,
        split_groups=True,
        max_parts=asset.max_parts,
        base_scale=asset.base_scale,
        sha256=asset.sha256,
    )
