"""The one seed rule."""

import hashlib

import numpy as np
import pytest

from cadgrasp.errors import ConfigError
from cadgrasp.seeds import derive_seed, rng


def test_derived_seeds_are_stable_and_distinct():
    assert derive_seed(0, "dense_00000", "view", 3) == derive_seed(0, "dense_00000", "view", 3)
    seeds = {derive_seed(s, scene, k) for s in (0, 1) for scene in ("a", "b") for k in range(50)}
    assert len(seeds) == 2 * 2 * 50 and all(0 <= s < 2**60 for s in seeds)
    assert derive_seed(0, np.int64(3)) == derive_seed(0, 3)
    np.testing.assert_array_equal(rng(7, "x", 1).random(4), rng(7, "x", 1).random(4))


def test_the_rule_is_the_one_synthesis_used_before():
    # grasps of data/train_small were seeded with sha256(f"{seed}:{scene}:{obj}:{round}")[:15]
    old = int(hashlib.sha256(b"0:dense_00003:random_urdfs_031:1").hexdigest()[:15], 16)
    assert derive_seed(0, "dense_00003", "random_urdfs_031", 1) == old


@pytest.mark.parametrize("bad", [("a:b",), ("scene", "x:1")])
def test_keys_with_the_separator_fail_clearly(bad):
    # (wrong-typed keys are caught by the signature's runtime type check in tests, by ConfigError otherwise)
    with pytest.raises(ConfigError, match="must not contain ':'"):
        derive_seed(0, *bad)
