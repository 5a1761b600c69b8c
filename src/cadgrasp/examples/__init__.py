"""Bundled example inputs (a box scene and a firm LEAP grasp of it), used by ``cadgrasp demo``."""

from pathlib import Path

EXAMPLES_DIR = Path(__file__).resolve().parent
BOX_SCENE = EXAMPLES_DIR / "box_scene.json"
BOX_GRASPS = {"leap": EXAMPLES_DIR / "box_grasps.json", "allegro": EXAMPLES_DIR / "box_grasps_allegro.json"}
"""Hand-designed grasps of the box (``scripts/design_box_grasp.py``), per hand."""
