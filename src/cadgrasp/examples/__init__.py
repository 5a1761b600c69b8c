"""Bundled example inputs of ``cadgrasp demo``: a held-out test scene (the learned demo), and a box scene with a
firm hand-designed LEAP grasp of it (the oracle demo, ``--oracle``)."""

from pathlib import Path

EXAMPLES_DIR = Path(__file__).resolve().parent
BOX_SCENE = EXAMPLES_DIR / "box_scene.json"
BOX_GRASPS = {"leap": EXAMPLES_DIR / "box_grasps.json", "allegro": EXAMPLES_DIR / "box_grasps_allegro.json"}
"""Hand-designed grasps of the box (``scripts/design_box_grasp.py``), per hand."""
DEMO_SCENE = EXAMPLES_DIR / "demo_scene.json"
"""A copy of ``data/test/loose_00000.json``: two objects of the object-disjoint test split (random_urdfs 810 and
926, fetched with ``cadgrasp assets fetch``), never seen by the shipped weights."""
