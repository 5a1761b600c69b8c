"""Everything a synthesized dataset folder needs for training and the benchmarks, in one resumable command.

``cadgrasp data prepare DIR`` runs, in order, each as its own resumable job (:mod:`cadgrasp.data.jobs`):

1. ``render``: depth and segmentation views of every scene (``DIR/views``);
2. ``graspness``: per-point graspness labels of every view from the stored grasps (``DIR/graspness``);
3. ``ibs``: the sparse IBS label of every stored grasp, with the visibility flags of every view (``DIR/ibs``).

A step whose folder was made before reuses that folder's stored settings (``DIR/<job>/config.json``), so a rerun
(or a folder someone else started) never asks for options it cannot know; a finished step only checks its files.
The grasps themselves come from ``cadgrasp synth DIR`` (hours, not minutes), which this command never runs.
"""

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cadgrasp.data.executor import Executor
from cadgrasp.data.graspness import GraspnessConfig, compute_dataset_graspness
from cadgrasp.data.ibs_labels import IBSDatasetConfig, compute_dataset_ibs
from cadgrasp.data.jobs import Progress
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.render import RenderConfig, render_scenes
from cadgrasp.errors import CadGraspError
from cadgrasp.formats.manifest import load_job_config

STEPS = ("render", "graspness", "ibs")
"""The jobs ``prepare_dataset`` runs, in order (their folder names in DIR)."""


@dataclass(frozen=True)
class PrepareReport:
    """The summaries of the three jobs (each job's own summary dict, as its command's ``--json`` prints it) and
    the settings each ran with."""

    render: dict
    graspness: dict
    ibs: dict
    configs: dict[str, Any]
    """Per step, the resolved config dataclass it ran with."""

    def to_dict(self) -> dict:
        """JSON-ready: the three summaries under their step names."""
        return {"render": self.render, "graspness": self.graspness, "ibs": self.ibs}


def stored_or(layout: DatasetLayout, job: str, cls: type, default: Any) -> Any:
    """The config ``job`` stored in the folder (``DIR/<job>/config.json``), else ``default``."""
    path = layout.config(job)
    return load_job_config(path, cls) if path.is_file() else default


def prepare_dataset(
    folder: str | Path,
    views: int | None = None,
    device: str = "cpu",
    progress: Callable[[str], Progress | None] | None = None,
    executor: Executor | None = None,
) -> PrepareReport:
    """Render, label graspness and label IBS for the dataset ``folder`` (module docstring).

    ``views``: views per scene for a folder not rendered yet (None: ``RenderConfig``'s default); a folder rendered
    before keeps its own count, and another count is refused by the render job. ``progress(step)`` gives each
    step's progress reporter; ``executor`` runs the scenes elsewhere (Ray), with the same files."""
    layout = DatasetLayout(Path(folder))
    if not layout.scene_names():
        raise CadGraspError(f"{layout.root} holds no scene files; make them with `cadgrasp scenes generate DIR`")
    if not any(layout.find_grasps(s) for s in layout.scene_names()):
        raise CadGraspError(
            f"{layout.root} holds no grasp files (DIR/grasps/<scene>.npz); synthesize them first with "
            f"`cadgrasp synth {layout.root}`"
        )
    bar = progress or (lambda step: None)
    default_render = RenderConfig() if views is None else RenderConfig(views=views)
    render_cfg = stored_or(layout, "render", RenderConfig, default_render)
    if views is not None and render_cfg.views != views:
        raise CadGraspError(
            f"{layout.root}/views holds {render_cfg.views} views per scene; pass --views {render_cfg.views} (or "
            "leave it out) to resume, or render another count in a new dataset folder"
        )
    graspness_cfg = stored_or(layout, "graspness", GraspnessConfig, GraspnessConfig())
    ibs_cfg = stored_or(layout, "ibs", IBSDatasetConfig, dataclasses.replace(IBSDatasetConfig(), views="all"))
    rendered = render_scenes(layout.root, render_cfg, progress=bar("render"), executor=executor)
    labelled = compute_dataset_graspness(layout.root, bar("graspness"), graspness_cfg, executor=executor)
    ibs = compute_dataset_ibs(layout.root, ibs_cfg, device, progress=bar("ibs"), executor=executor)
    configs = {"render": render_cfg, "graspness": graspness_cfg, "ibs": ibs_cfg}
    return PrepareReport(rendered, labelled, ibs, configs)
