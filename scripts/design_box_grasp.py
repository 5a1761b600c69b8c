"""Design the bundled example grasps of the 5 x 5 x 10 cm box in cadgrasp/examples/box_scene.json.

Run: python scripts/design_box_grasp.py [leap|allegro]   (writes cadgrasp/examples/box_grasps*.json)
"""

import sys

from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
from cadgrasp.formats import load_scene, save_grasps
from cadgrasp.synthesis.box_grasps import design_top_grasp

GRIP_DEPTH = {"leap": 0.02, "allegro": 0.03}
"""How far below the box top the pads go [m] (chosen for robustness to +-5 mm / +-5 deg perturbations)."""
FINGERS = {"leap": (0, 1, 2), "allegro": (0, 1, 2)}
"""The fingertips pulled onto the faces: the thumb on one, index and middle on the other (the ring finger keeps
clear: three pads side by side on the 5 cm face cross each other)."""


def main(hand: str = "leap") -> None:
    box = load_scene(BOX_SCENE).objects[0]
    g = design_top_grasp(hand, box, GRIP_DEPTH[hand], verbose=True, fingers=FINGERS[hand])
    save_grasps(g, BOX_GRASPS[hand])
    print(f"wrote {BOX_GRASPS[hand]}")


if __name__ == "__main__":
    main(*sys.argv[1:2])
