"""Structures that are in a real camera's view but are not graspable objects: a wall, a bin's rim, large fixed boxes,
a robot's base beside the table, and the table's own edge (domain randomization of training views).

They are drawn per view (:func:`sample_fixtures`), placed outside the objects' footprint with a clearance, and
rendered with segment label 0 like the table: not objects, so they carry no graspness and no objectness. They exist in
the rendered views only; the simulator, the grasps and the IBS labels never see them (each keeps at least
``FixtureConfig.clearance_m`` from every object, beyond where the stored grasps' hands reach in most cases).

The renderer holds a fixed pool of fixture geoms (boxes and cylinders) and moves the unused ones out of sight, so a
scene's render model is built once for all its views.
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from cadgrasp.configs import check_fields
from cadgrasp.structures import Scene

BOX, CYLINDER = "box", "cylinder"
POOL = {BOX: 10, CYLINDER: 2}
"""Fixture geoms each render model holds (a bin takes 4 boxes, a robot base a cylinder and a box)."""
FLOOR_DEPTH_M = 0.75
"""Height of the table top above the floor [m] when the table's edge is in view."""


@dataclass(frozen=True)
class Fixture:
    """One static geom: ``kind`` box (``size`` half-extents [m]) or cylinder (radius, half-height [m]), placed at
    ``position`` [m] in the table frame, rotated by ``yaw_rad`` about the table's up axis."""

    kind: str
    size: tuple[float, ...]
    position: tuple[float, float, float]
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class TableEdge:
    """The table top as a finite slab: its edge is the line at ``distance_m`` from the workspace centre along the
    horizontal direction ``yaw_rad``; beyond it the floor, ``FLOOR_DEPTH_M`` below."""

    distance_m: float
    yaw_rad: float


@dataclass(frozen=True)
class FixtureSet:
    fixtures: tuple[Fixture, ...] = ()
    table_edge: TableEdge | None = None


@dataclass(frozen=True)
class FixtureConfig:
    """Probabilities per view of each kind of structure, and where they stand."""

    wall: float = 0.3
    bin: float = 0.2
    boxes: float = 0.3
    robot_base: float = 0.3
    table_edge: float = 0.4
    clearance_m: tuple[float, float] = (0.04, 0.25)
    """Gap between the objects' footprint and a fixture [m], drawn uniformly."""
    bin_margin_m: tuple[float, float] = (0.02, 0.08)
    """Gap between the objects' footprint and a bin's walls [m] (a bin round the objects)."""

    def __post_init__(self) -> None:
        check_fields(self, "[0, 1]", "wall", "bin", "boxes", "robot_base", "table_edge")


class _Footprint(NamedTuple):
    """The xy corners lo, hi (2,) [m] of the objects' bounding box, grown by each object's bounding radius."""

    lo: np.ndarray
    hi: np.ndarray


def _footprint(scene: Scene) -> _Footprint:
    from cadgrasp.scenes.generate import bounding_radius

    if not scene.objects:
        return _Footprint(np.full(2, -0.05), np.full(2, 0.05))
    xy = np.array([o.position[:2] for o in scene.objects])
    r = np.array([bounding_radius(o) for o in scene.objects])
    return _Footprint((xy - r[:, None]).min(0), (xy + r[:, None]).max(0))


def _beside(fp: _Footprint, yaw: float, gap: float) -> tuple[np.ndarray, np.ndarray]:
    """A point ``gap`` [m] beyond the footprint along the horizontal direction ``yaw``, and that direction (2,)."""
    d = np.array([np.cos(yaw), np.sin(yaw)])
    centre = (fp.lo + fp.hi) / 2
    half = (fp.hi - fp.lo) / 2
    reach = float(np.abs(d) @ half)  # the footprint box's support along d
    return centre + d * (reach + gap), d


def _clear_of(f: Fixture, eye: np.ndarray, reach_m: float = 0.3, below_m: float = 0.35) -> bool:
    """Whether fixture ``f`` keeps ``reach_m`` [m] from the camera at ``eye`` in the table plane, or stays ``below_m``
    below it."""
    top = f.position[2] + f.size[-1]
    if float(top) <= float(eye[2]) - below_m:
        return True
    half = max(f.size[0], f.size[1]) if f.kind == BOX else f.size[0]
    return bool(float(np.linalg.norm(np.asarray(f.position[:2]) - eye[:2])) - float(half) >= reach_m)


def sample_fixtures(
    scene: Scene, rng: np.random.Generator, config: FixtureConfig | None = None, eye: np.ndarray | None = None
) -> FixtureSet:
    """The structures of one view (each kind present with its probability), none within the clearance of an object.
    ``eye`` (3,) [m]: the camera's position; boxes and robot bases then stand more than 70 deg round from its direction
    as seen from the objects, a wall more than 110 deg (behind them), so that none hides the objects or holds the
    camera."""
    cfg = config or FixtureConfig()
    fp = _footprint(scene)
    out: list[Fixture] = []
    gap = lambda: float(rng.uniform(*cfg.clearance_m))  # noqa: E731
    centre = (fp.lo + fp.hi) / 2
    towards = None if eye is None else float(np.arctan2(eye[1] - centre[1], eye[0] - centre[0]))

    def side(least_deg: float = 70.0) -> float:
        """A direction from the objects, at least ``least_deg`` round from the camera's."""
        u = float(rng.uniform())
        if towards is None:
            return 2 * np.pi * u
        return towards + float(np.deg2rad(least_deg + u * (360.0 - 2 * least_deg)))

    if rng.uniform() < cfg.wall:
        yaw = side(110.0)  # behind the objects: a wall is long
        p, _ = _beside(fp, yaw, gap() + 0.01)
        h = float(rng.uniform(0.15, 0.4))
        out.append(Fixture(BOX, (0.01, 0.5, h), (float(p[0]), float(p[1]), h), yaw))
    if rng.uniform() < cfg.bin and len(out) + 4 <= POOL[BOX]:
        m = float(rng.uniform(*cfg.bin_margin_m))
        lo, hi = fp.lo - m, fp.hi + m
        h, t = float(rng.uniform(0.02, 0.06)), 0.006  # half-height of the rim, half-thickness
        cx, cy = (lo + hi) / 2
        hx, hy = (hi - lo) / 2 + t
        out += [
            Fixture(BOX, (t, hy, h), (float(lo[0] - t), float(cy), h)),
            Fixture(BOX, (t, hy, h), (float(hi[0] + t), float(cy), h)),
            Fixture(BOX, (hx, t, h), (float(cx), float(lo[1] - t), h)),
            Fixture(BOX, (hx, t, h), (float(cx), float(hi[1] + t), h)),
        ]
    if rng.uniform() < cfg.boxes:
        for _ in range(int(rng.integers(1, 3))):
            if len(out) >= POOL[BOX] - 1:
                break
            half = (float(rng.uniform(0.07, 0.2)), float(rng.uniform(0.07, 0.2)), float(rng.uniform(0.05, 0.2)))
            yaw = side()
            p, _ = _beside(fp, yaw, gap() + float(np.hypot(half[0], half[1])))  # any yaw keeps the gap
            out.append(Fixture(BOX, half, (float(p[0]), float(p[1]), half[2]), float(rng.uniform(0, np.pi))))
    if rng.uniform() < cfg.robot_base and len(out) < POOL[BOX]:
        r, hh = float(rng.uniform(0.06, 0.1)), float(rng.uniform(0.08, 0.2))
        yaw = side()
        p, _ = _beside(fp, yaw, gap() + r)
        out.append(Fixture(CYLINDER, (r, hh), (float(p[0]), float(p[1]), hh)))
        link = (float(rng.uniform(0.04, 0.06)), float(rng.uniform(0.04, 0.06)), float(rng.uniform(0.08, 0.15)))
        out.append(Fixture(BOX, link, (float(p[0]), float(p[1]), 2 * hh + link[2]), yaw))
    if eye is not None:  # none near the camera (a camera straight down has no side): it would fill the view
        out = [f for f in out if _clear_of(f, np.asarray(eye, float))]
    edge = None
    if rng.uniform() < cfg.table_edge:
        yaw = float(rng.uniform(0, 2 * np.pi))
        p, d = _beside(fp, yaw, gap())
        edge = TableEdge(float(p @ d), yaw)
    return FixtureSet(tuple(out), edge)
