"""Object sets: named collections of graspable objects with deterministic, object-disjoint train/test splits.

**Split rule.** Every object has a *split key*; it is in the **test** split when
``int(sha256(key), 16) mod 100 < 20`` (20 %), else in **train**. The rule looks at one object's key only, so
adding objects to a set never moves an existing object to the other split (stable as the set grows), and a
test object is never used by scenes generated with ``--split train`` (object-disjoint).

* Built-in sets (``primitives``, ``random_urdfs``, ``household``) use the key ``"<set>/<id>"`` (:func:`split_of`); their
  ids are fixed names, so this is stable, and it is the rule the committed datasets were split by.
* A folder of the user's meshes uses the key ``"sha256:<content hash of the mesh file>"``
  (:meth:`ObjectSet.split_key`): the split of a mesh follows its content, not the folder's name nor the file's
  name (the old ``"<folder name>/<stem>"`` key moved meshes between splits when a folder was renamed), and the
  same mesh is in the same split in every folder.

**Default split.** :attr:`ObjectSet.default_split` is used when no split is asked for (``split=None``):
``train`` for the built-in sets (their test split is held out for benchmarks), ``all`` for a user folder (a
user's own objects are all used unless a split is asked for).
"""

import hashlib
from abc import ABC, abstractmethod

from cadgrasp.errors import CadGraspError
from cadgrasp.structures import MeshAsset, PrimitiveAsset

SPLITS = ("train", "test", "all")
TEST_PERCENT = 20


def split_of_key(key: str) -> str:
    """``test`` or ``train`` for an object's split key (the rule above)."""
    h = int(hashlib.sha256(key.encode()).hexdigest(), 16)
    return "test" if h % 100 < TEST_PERCENT else "train"


def split_of(set_name: str, object_id: str) -> str:
    """The split of an object of a built-in set (key ``"<set>/<id>"``)."""
    return split_of_key(f"{set_name}/{object_id}")


class ObjectSet(ABC):
    name: str
    default_split: str = "train"
    """The split used when none is asked for (see the module docstring)."""

    @abstractmethod
    def all_ids(self) -> list[str]:
        """Every usable object id, sorted."""

    @abstractmethod
    def asset(self, object_id: str) -> PrimitiveAsset | MeshAsset:
        """The asset of one object."""

    def mass_kg(self, object_id: str) -> float | None:
        """The object's nominal mass [kg], or None where the set has none (scene generation then uses its
        ``object_mass``)."""
        return None

    def split_key(self, object_id: str) -> str:
        """What the split rule hashes for this object."""
        return f"{self.name}/{object_id}"

    def resolve_split(self, split: str | None) -> str:
        """``split``, or the set's default when None; checked."""
        split = self.default_split if split is None else split
        if split not in SPLITS:
            raise CadGraspError(f"unknown split {split!r}; use one of {SPLITS}")
        return split

    def ids(self, split: str | None = "all") -> list[str]:
        split = self.resolve_split(split)
        ids = self.all_ids()
        return ids if split == "all" else [i for i in ids if split_of_key(self.split_key(i)) == split]

    def require(self, split: str | None, needed: int, density: str) -> list[str]:
        """The ids of ``split``, or an error naming the options that fix a pool too small for ``density``."""
        split = self.resolve_split(split)
        pool = self.ids(split)
        if len(pool) >= needed:
            return pool
        n_all = len(self.all_ids())
        fixes = []
        if split != "all" and n_all >= needed:
            fixes.append("`--split all` (use every object of the set)")
        fixes.append("`--density loose` (1-2 objects per scene)")
        fixes.append("more objects in the set")
        raise CadGraspError(
            f"object set {self.name!r} has {len(pool)} objects in split {split!r} ({n_all} in all); a {density} "
            f"scene needs at least {needed}. Use " + ", or ".join(fixes)
        )
