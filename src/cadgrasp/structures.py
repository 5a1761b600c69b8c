"""Typed objects that stages hand each other.

Frames: the table frame has z up and the table top at z = 0. Lengths are metres,
angles radians, quaternions (w, x, y, z).
"""

from dataclasses import dataclass, field

import numpy as np

from cadgrasp.errors import InputError

PRIMITIVE_KINDS = ("box", "cylinder", "sphere", "capsule", "ellipsoid")
BUILTIN_OBJECT_SETS = ("primitives", "random_urdfs", "household")
"""Object sets that scene files refer to by set and id (resolved when a model is built)."""


@dataclass(frozen=True)
class PrimitiveAsset:
    """An analytic shape. ``size`` follows MuJoCo: box/ellipsoid half-extents (3,),
    cylinder/capsule (radius, half-length), sphere (radius,), all [m]."""

    kind: str
    size: tuple[float, ...]


@dataclass(frozen=True)
class MeshAsset:
    """A mesh object made of one or more convex parts (each one MuJoCo mesh geom).

    ``files`` are absolute paths (resolved against the scene file's folder on load); empty for an object of a
    built-in set loaded from a scene file, which :func:`cadgrasp.objects.resolve_mesh_asset` looks up by id. With
    ``split_groups`` every ``o``/``g`` group of an OBJ file is its own convex part (as in the
    random_urdfs set); otherwise every file is one part. Vertices are multiplied by ``base_scale``
    (the object set's unit scale, e.g. the URDF's 0.015) and then by the scene object's ``scale``.
    """

    files: tuple[str, ...]
    asset_id: str | None = None
    """Id in an object set, ``<set>/<id>`` (e.g. ``random_urdfs/042``); scene files then store only the id."""
    split_groups: bool = False
    max_parts: int | None = None
    """Keep at most this many parts (the largest by volume)."""
    base_scale: float = 1.0
    sha256: str | None = None
    """Content hash of a user mesh file (``asset_id`` ``user/<stem>``): scene files store it instead of paths, and
    :func:`cadgrasp.objects.resolve_mesh_asset` finds the prepared parts in the cache by it."""


@dataclass
class SceneObject:
    """One rigid object resting in the scene."""

    name: str
    asset: PrimitiveAsset | MeshAsset
    position: np.ndarray
    """(3,) [m], table frame."""
    quat_wxyz: np.ndarray
    """(4,) unit quaternion, table frame."""
    scale: float = 1.0
    mass: float = 0.1
    """[kg]; the evaluator protocol uses 0.1 kg for every object."""
    friction: float = 1.0


@dataclass
class Scene:
    """A table (plane z = 0) with objects on it."""

    objects: list[SceneObject]
    table_friction: float = 1.0
    name: str = "scene"
    meta: dict = field(default_factory=dict)

    def object_names(self) -> list[str]:
        return [o.name for o in self.objects]


@dataclass
class GraspSet:
    """N grasps of one hand. ``q`` follows the hand spec's joint order."""

    hand: str
    joint_names: tuple[str, ...]
    T_table_wrist: np.ndarray
    """(N, 4, 4) pose of the hand's root body (its 'wrist') in the table frame."""
    q: np.ndarray
    """(N, J) joint angles [rad]."""
    score: np.ndarray | None = None
    """(N,) optional, higher is better."""
    target: list[str | None] | None = None
    """Per grasp, the name of the object it was aimed at (None if unknown)."""
    point: np.ndarray | None = None
    """(N, 3) optional grasp point [m], table frame: the object surface point best aligned with the
    palm-to-fingertips axis; the origin of the grasp's IBS frame (see ``cadgrasp.ibs.grasp_point``)."""
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    """Optional per-grasp columns, each (N,) of bool, int, float or str (e.g. simulation verdicts)."""

    def __len__(self) -> int:
        return int(self.T_table_wrist.shape[0])

    def subset(self, idx: np.ndarray | list[int]) -> "GraspSet":
        idx = np.asarray(idx, dtype=int)
        return GraspSet(
            self.hand,
            self.joint_names,
            self.T_table_wrist[idx],
            self.q[idx],
            None if self.score is None else self.score[idx],
            None if self.target is None else [self.target[i] for i in idx],
            None if self.point is None else self.point[idx],
            {k: np.asarray(v)[idx] for k, v in self.extras.items()},
        )


@dataclass
class DepthView:
    """One depth image of a scene (rendered or from a real camera).

    Camera frame: OpenCV (x right, y down, z forward); ``T_table_camera`` maps it to the table frame.
    """

    depth: np.ndarray
    """(H, W) float32 z-depth [m]; 0 = no measurement."""
    K: np.ndarray
    """(3, 3) pinhole intrinsics [px]."""
    T_table_camera: np.ndarray
    """(4, 4) camera pose in the table frame."""
    segmentation: np.ndarray | None = None
    """(H, W) int16: 0 table, k + 1 scene object k, -1 nothing; None for real cameras."""
    scene: str | None = None
    """Scene reference (file name or scene name)."""
    view_index: int = 0
    backend: str = "unknown"
    """``gl``, ``raycast`` or ``camera`` (a real sensor)."""
    noise: bool = False

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])


@dataclass
class Observation:
    """What the models see: a single-view point cloud, in the table and camera frames."""

    points_table: np.ndarray
    """(N, 3) float32 [m]."""
    T_table_camera: np.ndarray | None
    """(4, 4) or None when only table-frame points are known."""
    labels: np.ndarray | None = None
    """(N,) int16 segmentation per point (0 table, k + 1 object k), None if unknown."""
    source: str = ""
    pixel_index: np.ndarray | None = None
    """(N,) int64 flat pixel index (v W + u) of each point in its depth view, None if not from a view."""
    image_hw: tuple[int, int] | None = None
    """(H, W) [px] of the depth view ``pixel_index`` refers to (W decodes v W + u); None if unknown."""

    @property
    def points_camera(self) -> np.ndarray:
        """(N, 3) points in the camera frame (needs ``T_table_camera``)."""
        if self.T_table_camera is None:
            raise InputError(
                "this observation has no camera pose (T_table_camera is None); use points_table, or build the "
                "Observation with the camera pose"
            )
        T = np.linalg.inv(self.T_table_camera)
        return (self.points_table @ T[:3, :3].T + T[:3, 3]).astype(np.float32)

    @property
    def camera_centre_table(self) -> np.ndarray | None:
        """(3,) [m] where the camera was, table frame (the viewpoint of the cloud); None without a camera pose."""
        return None if self.T_table_camera is None else np.asarray(self.T_table_camera, dtype=np.float64)[:3, 3]

    def __len__(self) -> int:
        return int(self.points_table.shape[0])


IBS_RESOLUTION = 40
"""Voxels per axis of the IBS grid (the paper's 40), declared once: the grid, the label files, the IBS model and its
UNet default to it."""
IBS_EXTENT_M = 0.2
"""Edge of the IBS cube [m] (0.2 m / 40 = 5 mm voxels)."""


@dataclass
class SparseIBS:
    """A sparse IBS in its grasp's IBS frame: three sets of flat voxel indices (see ``cadgrasp.ibs.grid``).

    ``other`` and ``thumb`` are disjoint contact sets; palm contacts count as ``other`` (as the official
    labels). Both are subsets of ``occupancy`` for labels made by cadgrasp.
    """

    occupancy: np.ndarray
    """(M,) int64 flat indices of IBS-surface voxels."""
    other: np.ndarray
    """(K,) int64 other-finger (and palm) contact voxels."""
    thumb: np.ndarray
    """(L,) int64 thumb contact voxels."""
    T_table_ibs: np.ndarray
    """(4, 4) IBS frame in the table frame: [R_table_palm | grasp point]."""
    resolution: int = IBS_RESOLUTION
    extent_m: float = IBS_EXTENT_M
    grasp_index: int = -1
    target: str | None = None
    scene: str | None = None


IBS_CLOUD_SOURCES = ("observed", "complete")
"""Where an IBS candidate's point cloud comes from: a camera's single view, or the complete scene geometry
(known only in simulation: an oracle option)."""


@dataclass
class WristPoseCandidates:
    """K wrist-pose candidates of stage 1 (the first half of the paper's stage 1), one IBS frame each.

    Each candidate is an IBS frame: origin at the grasp point, rotation that of the palm frame
    (``cadgrasp.ibs.frame``), both expressed in ``frame``.
    """

    rotation: np.ndarray
    """(K, 3, 3) R_frame_ibs: the IBS (palm) frame's rotation in ``frame``."""
    point: np.ndarray
    """(K, 3) grasp point [m] in ``frame`` (the IBS frame's origin)."""
    score: np.ndarray
    """(K,) higher is better (the oracle gives every ground-truth candidate 1)."""
    seed_index: np.ndarray
    """(K,) int64: which seed made each candidate (stage 1's sampled seed; the oracle: the grasp's index)."""
    frame: str = "table"
    """Frame of ``rotation`` and ``point``: ``table`` (z up, table top at z = 0) or ``camera`` (OpenCV)."""

    def __post_init__(self) -> None:
        K = len(self.point)
        shapes = {
            "rotation": (self.rotation, (K, 3, 3)),
            "point": (self.point, (K, 3)),
            "score": (self.score, (K,)),
            "seed_index": (self.seed_index, (K,)),
        }
        for name, (a, shape) in shapes.items():
            if np.shape(a) != shape:
                raise InputError(f"WristPoseCandidates.{name} has shape {np.shape(a)}; expected {shape}")
        if self.frame not in ("table", "camera"):
            raise InputError(f"WristPoseCandidates.frame = {self.frame!r}; use 'table' or 'camera'")

    def __len__(self) -> int:
        return int(len(self.point))

    def T_frame_ibs(self) -> np.ndarray:
        """(K, 4, 4) the IBS frames in ``frame``."""
        T = np.tile(np.eye(4), (len(self), 1, 1))
        T[:, :3, :3] = self.rotation
        T[:, :3, 3] = self.point
        return T


@dataclass
class IBSCandidate:
    """One sparse IBS proposed by stage 1, with the point cloud stage 2 reads it against.

    The cloud gives the IBS normals their hand side, feeds the force-closure filter and so decides the
    kept contacts; at inference it is the camera's single-view cloud (``cloud_source = "observed"``); the
    complete scene geometry (``"complete"``) is an oracle option. The force-closure fields are filled by the
    IBS ranking (``cadgrasp.ibs.ranking.score_candidate``); None before it.
    """

    ibs: SparseIBS
    cloud: np.ndarray
    """(N, 3) [m] table frame: the points the IBS was made from (table points included)."""
    cloud_source: str = "observed"
    """One of ``IBS_CLOUD_SOURCES``."""
    kept_other: np.ndarray | None = None
    """(C,) int64 flat voxel indices of the other-finger contacts in clusters that pass the force-closure
    test (a subset of ``ibs.other``); None before ranking."""
    kept_thumb: np.ndarray | None = None
    """(D,) int64 flat voxel indices of the thumb contacts used (all of ``ibs.thumb``); None before ranking."""
    fc_score: float | None = None
    """Force-closure score Q in [-1, 1] (-inf when invalid); None before ranking."""
    valid: bool | None = None
    """Passes the force-closure filter (the official pipeline makes no grasp from an invalid IBS)."""
    wrist_index: int = -1
    """Index of the wrist-pose candidate it came from (-1: unknown)."""
    viewpoint: np.ndarray | None = None
    """(3,) [m] table frame: where an observed cloud was seen from (the camera centre). It orients the cloud's
    normals (outward = towards the camera) for stage 2's observed-surface term; None: no such term for it."""

    def __post_init__(self) -> None:
        if self.cloud_source not in IBS_CLOUD_SOURCES:
            raise InputError(f"IBSCandidate.cloud_source = {self.cloud_source!r}; use one of {IBS_CLOUD_SOURCES}")
        self.cloud = np.asarray(self.cloud, dtype=np.float64).reshape(-1, 3)
        if self.viewpoint is not None:
            self.viewpoint = np.asarray(self.viewpoint, dtype=np.float64).reshape(-1)
            if self.viewpoint.shape != (3,) or not np.all(np.isfinite(self.viewpoint)):
                raise InputError(
                    f"IBSCandidate.viewpoint must be a finite (3,) camera position [m] in the table frame, "
                    f"got {self.viewpoint}; pass observation.camera_centre_table or None"
                )

    @property
    def ranked(self) -> bool:
        return self.valid is not None


@dataclass
class RankedGrasps:
    """Stage 2's output for a batch of IBS candidates: one grasp per optimized candidate, best first."""

    grasps: GraspSet
    """(G grasps) table frame, sorted by ``energy`` (lowest first); ``grasps.score`` = -energy."""
    energy: np.ndarray
    """(G,) final stage-2 energy of each grasp (its residual; lower is better)."""
    candidate_index: np.ndarray
    """(G,) int64: the index, in the candidate list given to stage 2, of the IBS each grasp came from."""
    terms: dict[str, np.ndarray] = field(default_factory=dict)
    """Per energy term, (G,) for each grasp."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds per stage, e.g. ``stage1``, ``ibs_ranking``, ``inputs``, ``optimization``."""
    skipped: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """(S,) int64 candidate indices not optimized (they failed the force-closure filter)."""
    candidates: list[IBSCandidate] = field(default_factory=list)
    """The candidates given to stage 2, ranked (force-closure fields filled); ``candidate_index`` points here."""
    success_probability: np.ndarray | None = None
    """(G,) the grasp critic's P(strict success) of each grasp (``PipelineConfig.critic``); None without a critic."""
    without_critic: "RankedGrasps | None" = None
    """With a critic: what stage 2's energy alone would have returned from the same particles (lowest final energy per
    IBS, energy order), with the critic's probabilities; for paired comparisons (``bench oracle --critic``)."""

    def __len__(self) -> int:
        return len(self.grasps)

    def in_candidate_order(self) -> GraspSet:
        """The grasps sorted by ``candidate_index`` (the order the candidates were given in)."""
        return self.grasps.subset(np.argsort(self.candidate_index, kind="stable"))
