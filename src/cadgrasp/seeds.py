"""The one seed rule: every random stream is named by (seed, key, key, ...) and derived by hashing.

A stream's seed is ``derive_seed(seed, *keys)``: the first 15 hex digits (60 bits) of
``sha256("seed:key1:key2:...")``, ints and strings written with ``str``. The keys name the stream by what
it belongs to (a scene, an object or view index, a round, a purpose such as ``"view"`` or ``"noise"``),
never by an item's position in a requested list, so a stream does not depend on which other items a run
asked for, nor on the order or the machine they ran on.

The encoding is the one grasp synthesis used before this module existed (``round_seed``), so the
committed ``data/train_small`` grasps are still reproduced by today's code. Keys must not contain ``:``,
which would make two different key tuples encode alike.
"""

import hashlib

import numpy as np

from cadgrasp.errors import ConfigError

SEED_BITS = 60
"""Bits of a derived seed (15 hex digits): fits int64 and numpy's SeedSequence."""


def derive_seed(seed: int | np.integer, *keys: str | int | np.integer) -> int:
    """The seed (0 <= s < 2**60) of the stream named by ``keys`` under the run's ``seed``."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ConfigError("seed", "seed", seed, "must be an integer")
    parts = [str(int(seed))]
    for k in keys:
        if isinstance(k, bool) or not isinstance(k, (str, int, np.integer)):
            raise ConfigError("seed", "key", k, "keys must be str or int (a scene, object, view index or round)")
        s = str(int(k)) if isinstance(k, (int, np.integer)) else k
        if ":" in s:
            raise ConfigError("seed", "key", k, "keys must not contain ':' (the separator of the encoding)")
        parts.append(s)
    return int(hashlib.sha256(":".join(parts).encode()).hexdigest()[: SEED_BITS // 4], 16)


def rng(seed: int | np.integer, *keys: str | int | np.integer) -> np.random.Generator:
    """A fresh numpy generator for the stream ``(seed, *keys)``."""
    return np.random.default_rng(derive_seed(seed, *keys))
