"""The oracle stage 1: ground-truth IBS of known grasps (simulation only), as IBS candidates.

``OracleStage1`` labels the sparse IBS of given grasps from the complete scene geometry
(``cadgrasp.ibs.IBSLabeler``), so it stands in for a perfect learned stage 1. What it attaches as the
candidate's cloud is a choice: ``observed`` (default) the single view's partial cloud, as a camera gives
it; ``complete`` the complete-scene point set the labels were made from (an oracle option: no camera sees
it). Stage 2 orients IBS normals, filters contacts by force closure and places its penetration
constraints against that cloud.

``oracle_view`` renders the view the oracle uses for a scene file: the first of ``tries`` seeded camera
poses (``sample_views`` around the scene's objects, seed derived from the scene name) in which every
requested target object covers at least ``min_target_pixels`` pixels, else the pose where the least
visible target is seen most.
"""

from dataclasses import dataclass, field

import numpy as np

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.ibs.labels import IBSLabelConfig, IBSLabeler
from cadgrasp.rendering import CameraIntrinsics, CloudConfig, SceneRenderer, sample_views, view_to_observation
from cadgrasp.seeds import derive_seed
from cadgrasp.structures import (
    IBS_CLOUD_SOURCES,
    DepthView,
    GraspSet,
    IBSCandidate,
    Observation,
    Scene,
    SparseIBS,
    WristPoseCandidates,
)


@dataclass(frozen=True)
class OracleViewConfig:
    """Which single view the oracle takes of a scene."""

    tries: int = 16
    """Seeded camera poses tried, in order."""
    min_target_pixels: int = 200
    """A pose sees a target when the target covers at least this many pixels."""
    width: int = 640
    """Image width [px] (the dataset's render size)."""
    height: int = 480
    """Image height [px]."""
    backend: str = "auto"
    """Renderer backend: ``gl``, ``raycast`` or ``auto`` (GL when available; both agree to ~1e-5 m)."""
    cloud: CloudConfig = field(default_factory=CloudConfig)
    """Back-projection, crop and resampling of the depth image."""
    seed: int = 0
    """Base seed; a scene's view seed is derived from it and the scene name."""

    def __post_init__(self) -> None:
        for name in ("tries", "width", "height"):
            if getattr(self, name) < 1:
                raise ConfigError("OracleViewConfig", name, getattr(self, name), "must be >= 1")
        if self.min_target_pixels < 0:
            raise ConfigError("OracleViewConfig", "min_target_pixels", self.min_target_pixels, "must be >= 0")


def _view_seed(scene_name: str, seed: int) -> int:
    return derive_seed(seed, scene_name, "oracle-view")


@dataclass
class OracleView:
    """The view ``oracle_view`` chose, and why."""

    view: DepthView
    observation: Observation
    try_index: int
    """Which of the seeded poses it is (0-based)."""
    target_pixels: dict[str, int]
    """Pixels of each requested target in the depth image."""


def oracle_view(scene: Scene, targets: list[str] | None = None, config: OracleViewConfig | None = None) -> OracleView:
    """The oracle's single view of ``scene`` that sees every object in ``targets`` (default: all objects)."""
    cfg = config or OracleViewConfig()
    names = scene.object_names()
    if not names:
        raise InputError(f"scene {scene.name!r} has no objects; the oracle view looks at its objects")
    want = list(dict.fromkeys(targets)) if targets else names
    missing = [t for t in want if t not in names]
    if missing:
        raise InputError(f"targets {missing} are not objects of scene {scene.name!r} (objects: {names})")
    centre = np.mean([o.position for o in scene.objects], axis=0) * np.array([1.0, 1.0, 0.0])
    seed = _view_seed(scene.name, cfg.seed)
    poses = sample_views(cfg.tries, seed, centre=tuple(centre))
    renderer = SceneRenderer(scene, CameraIntrinsics().resized(cfg.width, cfg.height), backend=cfg.backend)
    best = None
    try:
        for k, T in enumerate(poses):
            view = renderer.render(T, view_index=k)
            counts = np.bincount(view.segmentation.ravel().astype(np.int64) + 1, minlength=len(names) + 2)
            px = {t: int(counts[names.index(t) + 2]) for t in want}  # label k + 1 is object k; -1 is shifted to 0
            if best is None or min(px.values()) > min(best[2].values()):
                best = (k, view, px)
            if min(px.values()) >= cfg.min_target_pixels:
                break
    finally:
        renderer.close()
    k, view, px = best
    view.scene = scene.name
    return OracleView(view, view_to_observation(view, cfg.cloud, seed=seed), k, px)


class OracleStage1:
    """Ground-truth IBS candidates of known grasps in a known scene (see the module docstring)."""

    def __init__(
        self,
        scene: Scene,
        grasps: GraspSet,
        cloud_source: str = "observed",
        label_config: IBSLabelConfig | None = None,
        device: str = "cpu",
    ) -> None:
        if cloud_source not in IBS_CLOUD_SOURCES:
            raise ConfigError("OracleStage1", "cloud_source", cloud_source, f"use one of {IBS_CLOUD_SOURCES}")
        if not len(grasps):
            raise InputError("OracleStage1 needs at least one grasp to label")
        self.scene, self.grasps, self.cloud_source = scene, grasps, cloud_source
        self.labeler = IBSLabeler(scene, grasps.hand, label_config, device)
        self._labels: list[SparseIBS] | None = None

    @property
    def labels(self) -> list[SparseIBS]:
        """The ground-truth sparse IBS of every grasp (computed once)."""
        if self._labels is None:
            self._labels = self.labeler.label(self.grasps)
        return self._labels

    def wrist_poses(self) -> WristPoseCandidates:
        """The grasps' IBS frames as wrist-pose candidates (table frame; seed index = grasp index)."""
        T = np.stack([ibs.T_table_ibs for ibs in self.labels])
        n = len(T)
        return WristPoseCandidates(T[:, :3, :3].copy(), T[:, :3, 3].copy(), np.ones(n), np.arange(n), "table")

    def candidates(self, cloud_source: str, observation: Observation | None = None) -> list[IBSCandidate]:
        """One unranked candidate per grasp, in grasp order, with the cloud of ``cloud_source``."""
        if cloud_source not in IBS_CLOUD_SOURCES:
            raise ConfigError("OracleStage1", "cloud_source", cloud_source, f"use one of {IBS_CLOUD_SOURCES}")
        if cloud_source == "observed":
            if observation is None or not len(observation):
                raise InputError(
                    "the observed cloud source needs an Observation with points (e.g. from "
                    "cadgrasp.stage1.oracle_view); or choose cloud_source='complete' (oracle only)"
                )
            cloud = np.asarray(observation.points_table, dtype=np.float64)
        # the complete scene has no viewpoint: no observed-surface term
        eye = observation.camera_centre_table if cloud_source == "observed" else None
        out = []
        for k, ibs in enumerate(self.labels):
            if cloud_source == "complete":
                cloud = self.labeler.scene_points.scene_set(ibs.T_table_ibs[:2, 3])
            out.append(IBSCandidate(ibs, cloud, cloud_source, wrist_index=k, viewpoint=eye))
        return out

    def propose(self, observation: Observation | None) -> list[IBSCandidate]:
        return self.candidates(self.cloud_source, observation)
