"""Embedded primitive objects: 1,000 boxes, cylinders, spheres, capsules and ellipsoids.

Object ``k`` (id ``"000"`` ... ``"999"``) is drawn from ``numpy.random.default_rng([20251213, k])``,
so it is the same on every machine. Sizes (full extents) are typical of graspable household
objects, longest side 3-20 cm, and narrow enough for a hand to close around:

| kind | parameters (MuJoCo sizes) |
|---|---|
| box | half-extents: two in U[1.5, 4.5] cm, one in U[1.5, 10] cm |
| cylinder | radius U[1.5, 4.5] cm, half-height U[1.5, 10] cm |
| sphere | radius U[1.5, 4.5] cm |
| capsule | radius U[1.5, 3.5] cm, half-length U[0.5, 6.5] cm |
| ellipsoid | semi-axes U[1.5, 4.5], U[1.5, 4.5], U[1.5, 10] cm |
"""

import numpy as np

from cadgrasp.errors import UnknownNameError
from cadgrasp.objects.base import ObjectSet
from cadgrasp.structures import PrimitiveAsset

KINDS = ("box", "cylinder", "sphere", "capsule", "ellipsoid")
_SEED = 20251213


class PrimitiveSet(ObjectSet):
    name = "primitives"

    def __init__(self, count: int = 1000) -> None:
        self.count = count

    def all_ids(self) -> list[str]:
        return [f"{k:03d}" for k in range(self.count)]

    def asset(self, object_id: str) -> PrimitiveAsset:
        try:
            k = int(object_id)
        except ValueError:
            k = -1
        if not 0 <= k < self.count:
            raise UnknownNameError("primitive object id", object_id, [f"000 ... {self.count - 1:03d}"])
        rng = np.random.default_rng([_SEED, k])
        kind = KINDS[int(rng.integers(len(KINDS)))]
        u = lambda lo, hi: float(rng.uniform(lo, hi)) / 100.0  # noqa: E731  (cm -> m)
        if kind == "box":
            size = (u(1.5, 4.5), u(1.5, 4.5), u(1.5, 10.0))
        elif kind == "cylinder":
            size = (u(1.5, 4.5), u(1.5, 10.0))
        elif kind == "sphere":
            size = (u(1.5, 4.5),)
        elif kind == "capsule":
            size = (u(1.5, 3.5), u(0.5, 6.5))
        else:
            size = (u(1.5, 4.5), u(1.5, 4.5), u(1.5, 10.0))
        return PrimitiveAsset(kind, tuple(round(s, 5) for s in size))
