"""The dataset folder a benchmark reads, checked before any work: one clear error saying what it must hold."""

from pathlib import Path

from cadgrasp.data.layout import DatasetLayout, is_reserved
from cadgrasp.errors import InputError

MAKE_SCENES = "`cadgrasp scenes generate --out DIR`"
MAKE_GRASPS = "`cadgrasp synth DIR` (or `python scripts/make_oracle_set.py DIR`)"


def dataset_layout(root: str | Path, *, grasps: bool = False) -> DatasetLayout:
    """The layout of ``root``, a folder holding scene files (and, with ``grasps``, at least one scene's grasps).

    Raises :class:`InputError` naming the folder, what it should contain and the command that makes it."""
    root = Path(root)
    needs = "scene files <scene>.json" + (" and grasps/<scene>.npz" if grasps else "")
    if not root.is_dir():
        what = "no such folder" if not root.exists() else "not a folder"
        raise InputError(f"{root}: {what}; pass a dataset folder holding {needs} (made by {MAKE_SCENES})")
    layout = DatasetLayout(root)
    scenes = sorted(p for p in root.glob("*.json") if not is_reserved(p.name))
    if not scenes:
        raise InputError(f"{root} holds no scene files (<scene>.json); make them with {MAKE_SCENES}")
    if grasps and not any(layout.find_grasps(p.stem) for p in scenes):
        raise InputError(f"{root} holds scene files but no grasps (grasps/<scene>.npz); make them with {MAKE_GRASPS}")
    return layout
