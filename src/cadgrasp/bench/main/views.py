"""The scenes and views of ``cadgrasp bench main|ablation|runtime``: test scenes per density, fixed seeded views.

Densities come from each scene file's ``meta.density`` (the generator writes it), else from the name prefix
(``loose_00003``). Views of a scene are ``sample_views`` poses seeded by the scene name (the same in every run
and for every method and seed), rendered with the project's renderer and back-projected with the original's
workspace crop (``view_to_observation``); the bench seed never moves them.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import InputError
from cadgrasp.formats import load_scene
from cadgrasp.rendering import CameraIntrinsics, CloudConfig, SceneRenderer, sample_views, view_to_observation
from cadgrasp.scenes.generate import DENSITIES
from cadgrasp.seeds import derive_seed
from cadgrasp.structures import Observation, Scene


@dataclass
class BenchView:
    """One fixed view of one test scene."""

    scene: Scene
    density: str
    view_index: int
    observation: Observation
    renderer_backend: str


def scene_density(scene: Scene) -> str | None:
    """The scene's density (``meta.density``, else the name's prefix), None when neither names one."""
    d = scene.meta.get("density") if isinstance(scene.meta, dict) else None
    if d in DENSITIES:
        return d
    prefix = scene.name.split("_", 1)[0]
    return prefix if prefix in DENSITIES else None


def select_scenes(
    layout: DatasetLayout, densities: tuple[str, ...], per_density: int | None
) -> dict[str, list[tuple[Path, Scene]]]:
    """Per requested density, its scene files in name order (the first ``per_density`` of them when set)."""
    out: dict[str, list[tuple[Path, Scene]]] = {d: [] for d in densities}
    for f in layout.scene_files():
        scene = load_scene(f)
        d = scene_density(scene)
        if d in out and (per_density is None or len(out[d]) < per_density):
            out[d].append((f, scene))
    if not any(out.values()):
        raise InputError(
            f"{layout.root} has no scene of density {', '.join(densities)} (scene meta.density or a name such as "
            "loose_00000); generate test scenes with `cadgrasp scenes generate --density D --out DIR`"
        )
    return out


def render_views(
    scene: Scene,
    density: str,
    n_views: int,
    size: tuple[int, int],
    n_points: int,
    backend: str = "auto",
) -> list[BenchView]:
    """``n_views`` fixed views of ``scene`` (poses and cloud draws seeded by the scene name only)."""
    objs = scene.objects
    centre = np.mean([o.position for o in objs], axis=0) * np.array([1.0, 1.0, 0.0]) if objs else np.zeros(3)
    poses = sample_views(n_views, derive_seed(0, scene.name, "bench-main-views"), centre=tuple(centre))
    renderer = SceneRenderer(scene, CameraIntrinsics().resized(*size), backend=backend)
    out = []
    try:
        for k, T in enumerate(poses):
            view = renderer.render(T, view_index=k)
            view.scene = scene.name
            obs = view_to_observation(view, CloudConfig(n_points=n_points), seed=derive_seed(0, scene.name, "cloud", k))
            if getattr(obs, "image_hw", None) is None:  # the scene network reads each point's pixel
                obs.image_hw = (view.height, view.width)
            out.append(BenchView(scene, density, k, obs, view.backend))
    finally:
        renderer.close()
    return out
