"""Shared fixtures. DEVICE comes from $CADGRASP_TEST_DEVICE (default cpu); GPU tests are marked ``gpu``."""

import os

import pytest
import torch

DEVICE = os.environ.get("CADGRASP_TEST_DEVICE", "cpu")
HANDS = ("leap", "allegro")


def pytest_collection_modifyitems(config, items):
    if not torch.cuda.is_available():
        skip = pytest.mark.skip(reason="CUDA not available")
        for item in items:
            if "gpu" in item.keywords:
                item.add_marker(skip)


@pytest.fixture(scope="session")
def box_scene():
    from cadgrasp.examples import BOX_SCENE
    from cadgrasp.formats import load_scene

    return load_scene(BOX_SCENE)


@pytest.fixture(scope="session")
def box_grasps():
    from cadgrasp.examples import BOX_GRASPS
    from cadgrasp.formats import load_grasps

    return {h: load_grasps(p) for h, p in BOX_GRASPS.items()}
