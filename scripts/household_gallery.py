"""The picture of the household object set in docs/scenes.md: a few objects of every category, upright in rows.

python scripts/household_gallery.py docs/images/household_objects.png [--per-category 5]
"""

import argparse

import numpy as np
from PIL import Image

from cadgrasp.objects import get_object_set
from cadgrasp.objects.household import CATEGORIES, household_object
from cadgrasp.rendering.camera import CameraIntrinsics, look_at
from cadgrasp.rendering.renderer import SceneRenderer
from cadgrasp.structures import Scene, SceneObject


def gallery_scene(per_category: int) -> Scene:
    """``per_category`` objects of each category (ids 0, 1, ...), one row per category, each resting upright."""
    s = get_object_set("household")
    objects = []
    for row, category in enumerate(CATEGORIES):
        for k in range(per_category):
            oid = f"{category}_{k:03d}"
            parts, mass = household_object(oid)
            V = np.concatenate([p[0] for p in parts])
            x = (k - (per_category - 1) / 2) * 0.27
            y = ((len(CATEGORIES) - 1) / 2 - row) * 0.27
            quat = np.array([1.0, 0.0, 0.0, 0.0])
            if category in ("tool", "fruit") and np.ptp(V[:, 2]) > 1.5 * np.ptp(V[:, 0]):  # long things lie down
                quat = np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])
                V = V @ np.array([[0, 0, -1], [0, 1, 0], [1, 0, 0]], float).T
            objects.append(SceneObject(oid, s.asset(oid), np.array([x, y, -V[:, 2].min()]), quat, mass=mass))
    return Scene(objects, name="household gallery")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--per-category", type=int, default=5)
    a = ap.parse_args()
    scene = gallery_scene(a.per_category)
    intr = CameraIntrinsics(width=1000, height=1000, fx=1000.0, fy=1000.0, cx=499.5, cy=499.5)
    renderer = SceneRenderer(scene, intr, backend="gl")
    rgb = renderer.render_rgb(look_at(np.array([0.0, -1.3, 1.9]), np.array([0.0, 0.0, 0.0])))
    if rgb is None:
        raise SystemExit("no OpenGL context (MUJOCO_GL=egl): the gallery needs the GL renderer")
    Image.fromarray(rgb).save(a.out)
    print(a.out)


if __name__ == "__main__":
    main()
