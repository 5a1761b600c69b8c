"""``household``: a built-in set of household-like objects, generated procedurally (no third-party meshes).

Eight categories of 50 objects each, 400 in all; object ``<category>_<k>`` (e.g. ``mug_007``) is drawn from
``numpy.random.default_rng([20261225, category index, k])``, so it is the same on every machine. Sizes are those of
real objects (full extents 2-25 cm, see the table in ``docs/scenes.md``):

| category | shape | convex parts |
|---|---|---|
| ``can`` | bevelled cylinder, r 2.6-4.2 cm, h 6-16 cm | 1 |
| ``bottle`` | body, shoulder, neck and cap, r 2.5-4.5 cm, h up to 25 cm | 4 |
| ``box`` | box, sides 2-8 / 4-16 / 6-25 cm | 1 |
| ``bowl`` | foot and a curved wall 4-6 mm thick round a real cavity, rim r 5-9 cm | 21 |
| ``mug`` | wall round a cavity, bottom, and (3 in 4) a C-shaped handle, r 3.5-4.8 cm | 13 or 16 |
| ``plate`` | base and a rising rim, r 7-12.5 cm | 13 |
| ``fruit`` | apple / orange, lemon, pear, banana | 1, 1, 2, 5 |
| ``tool`` | handle with a hammer head, spatula blade, brush head or thin shaft | 2 |

The convex parts are built directly (a wall is a ring of convex segments), so a concave object is simulated with its
cavity and handle opening: no convex decomposition runs, and none approximates. Parts of one object touch or overlap.

Every object has a nominal mass from its parts' volumes and a density per category (a full can 0.85 g/cm^3, ceramic
2.3 g/cm^3 of wall, ...), clipped to 20 g-1.5 kg: :meth:`HouseholdSet.mass_kg`; scene generation gives the objects
these masses (the evaluator's protocol still uses 0.1 kg for every object unless ``EvalConfig.object_mass`` is None).

Files: the parts of each object are written on first use to ``<cache>/objects/household/v<GENERATOR_VERSION>/<id>.obj``
(``$CADGRASP_HOME``); they are outputs of this module, remade whenever missing.
"""

import functools
from collections.abc import Callable

import numpy as np

from cadgrasp.errors import UnknownNameError
from cadgrasp.formats.meshes import Mesh, convex_hull, mesh_volume, write_obj
from cadgrasp.objects.base import ObjectSet
from cadgrasp.paths import cache_root
from cadgrasp.structures import MeshAsset

SET_NAME = "household"
CATEGORIES = ("can", "bottle", "box", "bowl", "mug", "plate", "fruit", "tool")
PER_CATEGORY = 50
GENERATOR_VERSION = 1
"""Bump when any object's geometry changes: the cache folder is versioned by it."""
_SEED = 20261225
MIN_MASS_KG, MAX_MASS_KG = 0.02, 1.5

Points = np.ndarray
"""(n, 3) points [m] whose convex hull is one part."""


def _ring(r: float, z: float, n: int = 24, phase: float = 0.0) -> Points:
    a = phase + 2 * np.pi * np.arange(n) / n
    return np.stack([r * np.cos(a), r * np.sin(a), np.full(n, z)], 1)


def _cylinder(r: float, z0: float, z1: float, bevel: float = 0.0, n: int = 24) -> Points:
    """A cylinder about z from z0 to z1 [m], its edges bevelled by ``bevel`` [m]."""
    if bevel <= 0:
        return np.concatenate([_ring(r, z0, n), _ring(r, z1, n)])
    return np.concatenate(
        [_ring(r - bevel, z0, n), _ring(r, z0 + bevel, n), _ring(r, z1 - bevel, n), _ring(r - bevel, z1, n)]
    )


def _frustum(r0: float, z0: float, r1: float, z1: float, n: int = 24) -> Points:
    return np.concatenate([_ring(r0, z0, n), _ring(r1, z1, n)])


def _box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> Points:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], float)


def _wall(profile: list[tuple[float, float, float]], segments: int, phase: float = 0.0) -> list[Points]:
    """A wall of revolution round a cavity as ``segments`` x (rows - 1) convex pieces. ``profile``: (z, inner radius,
    outer radius) [m] rows from bottom to top. Each piece spans one angular sector between two rows: the inner side is
    the chord (inside the cavity by r (1 - cos(pi / segments))), the outer side follows the arc at three angles."""
    parts = []
    step = 2 * np.pi / segments
    for s in range(segments):
        a0, a1 = phase + s * step, phase + (s + 1) * step
        outer_a = np.array([a0, (a0 + a1) / 2, a1])
        inner_a = np.array([a0, a1])
        for (za, ria, roa), (zb, rib, rob) in zip(profile[:-1], profile[1:]):
            pts = []
            for z, ri, ro in ((za, ria, roa), (zb, rib, rob)):
                pts += [[ro * np.cos(a), ro * np.sin(a), z] for a in outer_a]
                pts += [[ri * np.cos(a), ri * np.sin(a), z] for a in inner_a]
            parts.append(np.array(pts))
    return parts


def _blob(radii: tuple[float, float, float], rng: np.random.Generator, wobble: float, n: int = 160) -> Points:
    """A convex, slightly irregular ellipsoid (semi-axes ``radii`` [m]): Fibonacci-sphere points whose radius varies
    by up to ``wobble`` (a fraction) with two low-order lobes."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    a = np.pi * (1 + 5**0.5) * k
    u = np.stack([np.sqrt(1 - z * z) * np.cos(a), np.sqrt(1 - z * z) * np.sin(a), z], 1)
    d = rng.normal(size=(2, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    scale = 1 + wobble * (0.6 * (u @ d[0]) ** 2 + 0.4 * (u @ d[1]))
    return u * np.asarray(radii) * scale[:, None]


def _can(rng: np.random.Generator) -> tuple[list[Points], float]:
    r, h = rng.uniform(0.026, 0.042), rng.uniform(0.06, 0.16)
    return [_cylinder(r, 0.0, h, bevel=min(0.004, 0.1 * r))], 850.0


def _bottle(rng: np.random.Generator) -> tuple[list[Points], float]:
    rb, rn = rng.uniform(0.025, 0.045), rng.uniform(0.011, 0.016)
    hb, hs, hn, hc = (
        rng.uniform(0.09, 0.17),
        rng.uniform(0.02, 0.05),
        rng.uniform(0.02, 0.045),
        rng.uniform(0.012, 0.02),
    )
    hb = min(hb, 0.25 - hs - hn - hc)  # 25 cm tall at most
    z1, z2, z3 = hb, hb + hs, hb + hs + hn
    return [
        _cylinder(rb, 0.0, z1, bevel=0.004),
        _frustum(rb, z1, rn, z2),
        _cylinder(rn, z2, z3),
        _cylinder(rn + 0.002, z3, z3 + hc, bevel=0.001),
    ], 700.0


def _box_object(rng: np.random.Generator) -> tuple[list[Points], float]:
    a, b, c = rng.uniform(0.02, 0.08), rng.uniform(0.04, 0.16), rng.uniform(0.06, 0.25)
    return [_box((-a / 2, -b / 2, 0.0), (a / 2, b / 2, c))], 300.0


def _bowl(rng: np.random.Generator) -> tuple[list[Points], float]:
    R = rng.uniform(0.05, 0.09)
    H = min(rng.uniform(0.04, 0.075), 0.9 * R)
    t = rng.uniform(0.004, 0.006)
    rb = R * rng.uniform(0.45, 0.6)
    tb = t + 0.002
    shape = lambda z: rb + (R - rb) * (z / H) ** 0.6  # noqa: E731  (outer radius at height z)
    profile = [(z, shape(z) - t, shape(z)) for z in (0.0, H / 2, H)]
    return [_cylinder(rb, 0.0, tb, n=20), *_wall(profile, 10)], 2300.0


def _mug(rng: np.random.Generator) -> tuple[list[Points], float]:
    R, H, t = rng.uniform(0.035, 0.048), rng.uniform(0.08, 0.115), rng.uniform(0.0035, 0.005)
    tb = 0.006
    parts = [_cylinder(R - t / 2, 0.0, tb, n=20), *_wall([(0.0, R - t, R), (H, R - t, R)], 12, phase=np.pi / 12)]
    if rng.uniform() < 0.75:  # a C-shaped handle on +x: top bar, grip, bottom bar
        reach, span = rng.uniform(0.025, 0.035), H * rng.uniform(0.5, 0.7)
        bar, width = rng.uniform(0.008, 0.012), rng.uniform(0.012, 0.02)
        zc = 0.55 * H
        x0, x1 = R - t / 2, R + reach
        z0, z1 = zc - span / 2, zc + span / 2
        y = (-width / 2, width / 2)
        parts += [
            _box((x0, y[0], z1 - bar), (x1, y[1], z1)),
            _box((x1 - bar, y[0], z0), (x1, y[1], z1)),
            _box((x0, y[0], z0), (x1, y[1], z0 + bar)),
        ]
    return parts, 2300.0


def _plate(rng: np.random.Generator) -> tuple[list[Points], float]:
    R = rng.uniform(0.07, 0.125)
    rb, tb = R * rng.uniform(0.55, 0.7), rng.uniform(0.005, 0.008)
    h, t = rng.uniform(0.012, 0.025), rng.uniform(0.004, 0.006)
    return [_cylinder(rb, 0.0, tb, n=24), *_wall([(0.0, rb - t, rb), (h, R - t, R)], 12)], 2300.0


def _fruit(rng: np.random.Generator) -> tuple[list[Points], float]:
    kind = int(rng.integers(4))
    if kind == 0:  # apple / orange
        r = rng.uniform(0.033, 0.048)
        return [_blob((r, r, r * rng.uniform(0.85, 1.0)), rng, 0.08)], 850.0
    if kind == 1:  # lemon
        r = rng.uniform(0.026, 0.034)
        return [_blob((r, r, r * rng.uniform(1.3, 1.6)), rng, 0.05)], 900.0
    if kind == 2:  # pear: a large and a small lobe
        r1 = rng.uniform(0.03, 0.04)
        r2 = r1 * rng.uniform(0.55, 0.7)
        top = _blob((r2, r2, r2), rng, 0.04) + [0, 0, r1 + 0.6 * r2]
        return [_blob((r1, r1, r1), rng, 0.05), top], 900.0
    # banana: five lobes along an arc of radius 9-12 cm
    rc, r, span = rng.uniform(0.09, 0.12), rng.uniform(0.014, 0.019), np.deg2rad(rng.uniform(80, 110))
    angles = np.linspace(-span / 2, span / 2, 6)
    centres = np.stack([rc * np.sin(angles), np.zeros(6), -rc * np.cos(angles)], 1)
    taper = 1 - 0.35 * np.abs(np.linspace(-1, 1, 6))
    lobe = lambda i: _blob((r * taper[i],) * 3, rng, 0.02, n=60) + centres[i]  # noqa: E731
    return [np.concatenate([lobe(i), lobe(i + 1)]) for i in range(5)], 950.0


def _tool(rng: np.random.Generator) -> tuple[list[Points], float]:
    r, L = rng.uniform(0.011, 0.017), rng.uniform(0.09, 0.16)
    handle = _cylinder(r, 0.0, L, bevel=0.002, n=16)
    kind = int(rng.integers(4))
    if kind == 0:  # hammer head across the handle's end
        a, b, c = rng.uniform(0.02, 0.03), rng.uniform(0.07, 0.11), rng.uniform(0.02, 0.03)
        head = _box((-c / 2, -b / 2, L - 0.005), (c / 2, b / 2, L - 0.005 + a))
    elif kind == 1:  # spatula blade along the handle
        w, ln = rng.uniform(0.05, 0.07), rng.uniform(0.06, 0.09)
        head = _box((-0.002, -w / 2, L - 0.005), (0.002, w / 2, L - 0.005 + ln))
    elif kind == 2:  # brush head
        a, b, c = rng.uniform(0.04, 0.06), rng.uniform(0.04, 0.06), rng.uniform(0.02, 0.03)
        head = _box((-c / 2, -b / 2, L - 0.005), (c / 2, b / 2, L - 0.005 + a))
    else:  # a thin shaft (screwdriver, knife sharpener)
        head = _cylinder(0.004, L - 0.005, L + rng.uniform(0.06, 0.09), n=12)
    return [handle, head], 700.0


_BUILDERS: dict[str, Callable[[np.random.Generator], tuple[list[Points], float]]] = {
    "can": _can,
    "bottle": _bottle,
    "box": _box_object,
    "bowl": _bowl,
    "mug": _mug,
    "plate": _plate,
    "fruit": _fruit,
    "tool": _tool,
}


@functools.lru_cache(maxsize=512)
def household_object(object_id: str) -> tuple[tuple[Mesh, ...], float]:
    """The convex parts (vertices [m], centred on their bounding box) and the nominal mass [kg] of one object."""
    category, _, k = object_id.rpartition("_")
    if category not in _BUILDERS or not k.isdigit() or not 0 <= int(k) < PER_CATEGORY or len(k) != 3:
        raise UnknownNameError(
            "household object id", object_id, [f"{c}_000 ... {c}_{PER_CATEGORY - 1:03d}" for c in CATEGORIES]
        )
    rng = np.random.default_rng([_SEED, CATEGORIES.index(category), int(k)])
    points, density = _BUILDERS[category](rng)
    allp = np.concatenate(points)
    centre = (allp.min(0) + allp.max(0)) / 2
    parts = tuple(convex_hull(p - centre) for p in points)
    volume = sum(abs(mesh_volume(V, F)) for V, F in parts)
    return parts, float(np.clip(volume * density, MIN_MASS_KG, MAX_MASS_KG))


class HouseholdSet(ObjectSet):
    name = SET_NAME

    def __init__(self) -> None:
        self.root = cache_root() / "objects" / SET_NAME / f"v{GENERATOR_VERSION}"

    def all_ids(self) -> list[str]:
        return [f"{c}_{k:03d}" for c in CATEGORIES for k in range(PER_CATEGORY)]

    def category(self, object_id: str) -> str:
        return object_id.rpartition("_")[0]

    def mass_kg(self, object_id: str) -> float:
        return household_object(object_id)[1]

    def asset(self, object_id: str) -> MeshAsset:
        parts, _ = household_object(object_id)
        path = self.root / f"{object_id}.obj"
        if not path.is_file():  # an output of this module: (re)made when missing, atomically
            path.parent.mkdir(parents=True, exist_ok=True)
            write_obj(path, list(parts))
        return MeshAsset(files=(str(path),), asset_id=f"{self.name}/{object_id}", split_groups=True)
