"""Render views of every scene in a folder: ``<dir>/views/<scene>/view_XXXX.npz``, resumable.

View ``k`` of a scene uses camera pose ``sample_views(V, seed=hash(scene name, seed))[k]``, so views
are reproducible and a resumed run writes the same files. Existing readable view files are skipped.
"""

import hashlib
import sys
import time
from pathlib import Path

from cadgrasp.errors import CadGraspError, FormatError
from cadgrasp.formats import load_scene
from cadgrasp.formats.views import load_view, save_view
from cadgrasp.rendering import CameraIntrinsics, SceneRenderer, add_depth_noise, sample_views


def view_seed(scene_name: str, seed: int) -> int:
    return int(hashlib.sha256(f"{scene_name}:{seed}".encode()).hexdigest()[:12], 16)


def scene_files(folder: Path) -> list[Path]:
    files = sorted(p for p in Path(folder).glob("*.json") if p.name != "manifest.json")
    if not files:
        raise CadGraspError(f"{folder} holds no scene files (*.json); generate some with `cadgrasp scenes generate`")
    return files


def render_scenes(
    folder: str | Path,
    views: int,
    size: tuple[int, int] = (640, 480),
    backend: str = "auto",
    noise: bool = False,
    seed: int = 0,
    progress: bool = True,
) -> dict:
    folder = Path(folder)
    intr = CameraIntrinsics().resized(*size)
    files = scene_files(folder)
    t0 = time.perf_counter()
    made = skipped = 0
    from tqdm import tqdm

    used_backend = None
    for f in tqdm(files, desc="rendering", unit="scene", disable=not progress, file=sys.stderr):
        scene = load_scene(f)
        out_dir = folder / "views" / f.stem
        poses = sample_views(views, view_seed(scene.name, seed))
        todo = []
        for k in range(views):
            p = out_dir / f"view_{k:04d}.npz"
            try:
                if p.is_file():
                    load_view(p)
                    skipped += 1
                    continue
            except FormatError:
                pass
            todo.append((k, p))
        if not todo:
            continue
        r = SceneRenderer(scene, intr, backend=backend)
        used_backend = r.backend
        for k, p in todo:
            v = r.render(poses[k], view_index=k)
            v.scene = f.name
            if noise:
                v = add_depth_noise(v, seed=view_seed(scene.name, seed) + k)
            save_view(v, p)
            made += 1
        r.close()
    return {
        "scenes": len(files),
        "views_written": made,
        "views_skipped": skipped,
        "backend": used_backend,
        "size": list(size),
        "wall_s": time.perf_counter() - t0,
    }
