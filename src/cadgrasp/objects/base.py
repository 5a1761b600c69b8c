"""Object sets: named collections of graspable objects with deterministic train/test splits.

An object id is in the **test** split when ``sha256("<set>/<id>") mod 100 < 20`` (20 %), else in
**train**. The rule depends only on the name, so splits never change when a set grows, and test
objects are never used by scenes generated with ``--split train``.
"""

import hashlib
from abc import ABC, abstractmethod

from cadgrasp.errors import CadGraspError
from cadgrasp.structures import MeshAsset, PrimitiveAsset

SPLITS = ("train", "test", "all")
TEST_PERCENT = 20


def split_of(set_name: str, object_id: str) -> str:
    h = int(hashlib.sha256(f"{set_name}/{object_id}".encode()).hexdigest(), 16)
    return "test" if h % 100 < TEST_PERCENT else "train"


class ObjectSet(ABC):
    name: str

    @abstractmethod
    def all_ids(self) -> list[str]:
        """Every usable object id, sorted."""

    @abstractmethod
    def asset(self, object_id: str) -> PrimitiveAsset | MeshAsset:
        """The asset of one object."""

    def ids(self, split: str = "all") -> list[str]:
        if split not in SPLITS:
            raise CadGraspError(f"unknown split {split!r}; use one of {SPLITS}")
        ids = self.all_ids()
        return ids if split == "all" else [i for i in ids if split_of(self.name, i) == split]
