"""The picture of domain-randomized training views in docs/scenes.md: six views each of two data/train scenes.

python scripts/randomized_views_picture.py docs/images/randomized_views.png
Depth in grey (near dark, far light, missing black), object pixels tinted red; rendered with
``RenderConfig(randomize=True)`` into a temporary folder.
"""

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from cadgrasp.data.render import RenderConfig, render_scenes
from cadgrasp.formats.views import load_view

SCENES = ("dense_00005", "household_dense_00003")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--data", default="data/train")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for s in SCENES:
            shutil.copy(Path(a.data) / f"{s}.json", tmp)
        render_scenes(tmp, RenderConfig(views=6, size=(320, 240), randomize=True))
        rows = []
        for s in SCENES:
            row = []
            for k in range(6):
                v = load_view(Path(tmp) / "views" / s / f"view_{k:04d}.npz")
                grey = (255 * np.clip((v.depth - 0.2) / 1.4, 0, 1)).astype(np.uint8)
                grey[v.depth == 0] = 0
                rgb = np.stack([grey] * 3, -1)
                obj = v.segmentation > 0
                rgb[obj, 0] = np.minimum(255, rgb[obj, 0].astype(int) + 90)
                row.append(np.pad(rgb, ((2, 2), (2, 2), (0, 0)), constant_values=255))
            rows.append(np.concatenate(row, 1))
    Image.fromarray(np.concatenate(rows, 0)).quantize(64).save(a.out, optimize=True)  # a small file for the docs
    print(a.out)


if __name__ == "__main__":
    main()
