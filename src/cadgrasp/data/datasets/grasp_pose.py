"""(b) Seed point + feature index -> grasp rotation, grasp point and joints, camera frame (official section 3).

A sample is a view sample of :class:`ViewCloudDataset` (the backbone sees the whole cloud) plus ``grasps_per_view``
grasps of the scene, each tied to the cloud point (the *seed*) whose feature the wrist-pose heads read.

Assignment rule (DexGraspNet 2.0's training loader, ``shared/reference/official-implementation.md`` section 3):
per view, ``candidates_per_view`` (128) grasps are drawn uniformly over objects (an object with grasps uniformly,
then one of its grasps uniformly); a grasp is kept when a cloud point lies within ``radius_m`` (6 mm) of its
grasp point, and its seed is the nearest such point; the kept grasps are resampled with replacement to
``grasps_per_view`` (64). A view where none is kept has ``grasp_valid`` all False (and zero targets).

Targets, in the camera' frame (the augmented camera frame of the cloud; ``T_camera_table`` of the sample):
the IBS frame's rotation ``R_camera_ibs = R_camera_table R_table_wrist R_root_palm`` (the rotation the paper's
wrist-pose diffusion predicts and CADGrasp's IBS frame uses; for LEAP ``R_root_palm = I``, so it is the wrist
rotation), the grasp point (the IBS origin), the full wrist pose and the joints.
"""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from cadgrasp.data.datasets._common import GRASPS_FIX, DatasetError, homogeneous, stream, to_tensors
from cadgrasp.data.datasets.cloud import ViewCloudConfig, ViewCloudDataset
from cadgrasp.errors import ConfigError
from cadgrasp.formats import load_grasps
from cadgrasp.formats.ibs import load_ibs
from cadgrasp.kinematics.registry import get_hand
from cadgrasp.structures import GraspSet


@dataclass(frozen=True)
class GraspPoseConfig:
    cloud: ViewCloudConfig = field(default_factory=ViewCloudConfig)
    """The view cloud, its labels and augmentation (the grasps follow the same rotation)."""
    grasps_per_view: int = 64
    """Grasps per sample after resampling with replacement (official k = 64)."""
    candidates_per_view: int = 128
    """Grasps drawn per view before the visibility test (official 128)."""
    radius_m: float = 0.006
    """A grasp is assigned to the nearest cloud point within this distance of its grasp point [m] (official 6 mm)."""

    def __post_init__(self) -> None:
        for name in ("grasps_per_view", "candidates_per_view"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError("GraspPoseConfig", name, v, "must be an integer >= 1")
        if not self.radius_m > 0:
            raise ConfigError("GraspPoseConfig", "radius_m", self.radius_m, "must be > 0 [m] (official 0.006)")


@dataclass
class SceneGrasps:
    """One scene's grasps as the dataset uses them, table frame."""

    grasps: GraspSet
    point: np.ndarray
    """(G, 3) grasp points [m], table frame."""
    R_table_ibs: np.ndarray
    """(G, 3, 3) IBS-frame rotations (palm rotation) in the table frame."""
    groups: list[np.ndarray]
    """Grasp indices per target object (grasps without a target form one group)."""


class GraspPoseDataset(ViewCloudDataset):
    """View clouds with assigned grasps; deterministic in (seed, index, epoch).

    Sample dict: every key of :class:`ViewCloudDataset` plus (K = ``grasps_per_view``, J joints, frame camera')

    ==================== ============ ======= =====================================================
    key                  shape        dtype   meaning
    ==================== ============ ======= =====================================================
    ``seed_index``       (K,)         int64   row of ``points`` whose feature predicts the grasp
    ``seed_point``       (K, 3)       float32 ``points[seed_index]`` [m]
    ``point``            (K, 3)       float32 grasp point = IBS origin [m]
    ``R_camera_ibs``     (K, 3, 3)    float32 rotation of the IBS (palm) frame
    ``T_camera_wrist``   (K, 4, 4)    float32 hand root pose, translation [m]
    ``joints``           (K, J)       float32 joint angles [rad], the grasp file's ``joint_names`` order
    ``grasp_index``      (K,)         int64   row in ``grasps/<scene>.npz`` (-1 when invalid)
    ``grasp_valid``      (K,)         bool    False for padding in a view without an assigned grasp
    ==================== ============ ======= =====================================================
    """

    def __init__(self, root: str | Path, config: GraspPoseConfig | None = None) -> None:
        self.gcfg = config or GraspPoseConfig()
        super().__init__(root, self.gcfg.cloud)
        scenes = sorted({i.scene for i in self.items})
        have = [s for s in scenes if self.layout.find_grasps(s) is not None]
        if not have:
            raise DatasetError(
                f"no scene of {self.layout.root} with views has a grasp file (expected "
                f"{self.layout.grasps(scenes[0])}); {GRASPS_FIX}"
            )
        self._grasps: dict[str, SceneGrasps | None] = {}
        hands = {load_grasps(self.layout.find_grasps(s)).hand for s in have[:1]}
        self.hand = get_hand(hands.pop())
        self.joint_names = self.hand.joint_names

    def scene_grasps(self, scene: str) -> SceneGrasps | None:
        """The scene's grasps (loaded once), None without a grasp file or grasps."""
        if scene in self._grasps:
            return self._grasps[scene]
        gf = self.layout.find_grasps(scene)
        out = None
        if gf is not None:
            g = load_grasps(gf)
            if g.hand != self.hand.name:
                raise DatasetError(f"{gf} holds {g.hand} grasps but this dataset's are {self.hand.name}; use one hand")
            if len(g):
                out = SceneGrasps(
                    g, self._points(scene, g), g.T_table_wrist[:, :3, :3] @ self.hand.T_root_palm_np[:3, :3], []
                )
                names = np.array([t or "" for t in (g.target or [None] * len(g))])
                out.groups = [np.flatnonzero(names == n) for n in sorted(set(names))]
        self._grasps[scene] = out
        return out

    def _points(self, scene: str, g: GraspSet) -> np.ndarray:
        """Stored grasp points, else the IBS origins of ``ibs/<scene>.npz`` (the same rule computed them)."""
        if g.point is not None:
            return np.asarray(g.point, dtype=np.float64)
        p = self.layout.ibs(scene)
        if p.is_file():
            items, _, _ = load_ibs(p)
            pts = np.full((len(g), 3), np.nan)
            for it in items:
                if 0 <= it.grasp_index < len(g):
                    pts[it.grasp_index] = it.T_table_ibs[:3, 3]
            if np.isfinite(pts).all():
                return pts
        raise DatasetError(
            f"{self.layout.find_grasps(scene)} stores no grasp points (`point`) and {p} does not give them all; "
            f"{GRASPS_FIX} (synthesis stores points) or compute the IBS with `cadgrasp ibs label DIR`"
        )

    def sample(self, index: int, epoch: int = 0) -> dict[str, torch.Tensor]:
        arrays, ctx = self.sample_arrays(index, epoch)
        arrays.update(self.assign(ctx, epoch))
        return to_tensors(arrays)

    def assign(self, ctx: dict, epoch: int) -> dict[str, np.ndarray]:
        """Draw, test and resample the view's grasps (the rule in the module docstring); camera' frame."""
        K, J = self.gcfg.grasps_per_view, len(self.joint_names)
        out = {
            "seed_index": np.zeros(K, np.int64),
            "seed_point": np.zeros((K, 3), np.float32),
            "point": np.zeros((K, 3), np.float32),
            "R_camera_ibs": np.tile(np.eye(3, dtype=np.float32), (K, 1, 1)),
            "T_camera_wrist": np.tile(np.eye(4, dtype=np.float32), (K, 1, 1)),
            "joints": np.zeros((K, J), np.float32),
            "grasp_index": np.full(K, -1, np.int64),
            "grasp_valid": np.zeros(K, bool),
        }
        sg = self.scene_grasps(ctx["item"].scene)
        rng = stream(self.cfg.seed, ctx["item"], "grasps", epoch)
        if sg is None:
            return out
        groups = [g for g in sg.groups if len(g)]
        obj = rng.integers(len(groups), size=self.gcfg.candidates_per_view)
        cand = np.array([groups[o][rng.integers(len(groups[o]))] for o in obj])
        T_cam_table = ctx["T_camera_table"]  # table -> camera (unaugmented)
        p_cam = sg.point[cand] @ T_cam_table[:3, :3].T + T_cam_table[:3, 3]
        d, seed = cKDTree(ctx["points_camera"]).query(p_cam, distance_upper_bound=self.gcfg.radius_m)
        hit = np.isfinite(d)
        if not hit.any():
            return out
        pick = rng.choice(np.flatnonzero(hit), size=K, replace=True)
        gi, si = cand[pick], seed[pick]
        R_aug = ctx["R_aug"]
        T_aug_table = homogeneous(R_aug) @ T_cam_table  # table -> camera'
        out.update(
            seed_index=si.astype(np.int64),
            seed_point=(ctx["points_camera"][si] @ R_aug.T).astype(np.float32),
            point=(p_cam[pick] @ R_aug.T).astype(np.float32),
            R_camera_ibs=(T_aug_table[:3, :3] @ sg.R_table_ibs[gi]).astype(np.float32),
            T_camera_wrist=(T_aug_table @ sg.grasps.T_table_wrist[gi]).astype(np.float32),
            joints=sg.grasps.q[gi].astype(np.float32),
            grasp_index=gi.astype(np.int64),
            grasp_valid=np.ones(K, bool),
        )
        return out
