"""Force-closure ranking of IBS candidates (the paper's IBS ranking), without Open3D.

For one IBS:
1. Normals at the contact voxels by local PCA over the IBS-surface voxels within ``normal_radius``
   voxels (the eigenvector of the smallest eigenvalue), oriented toward the hand side: away from the
   nearest observed scene point (the IBS lies between scene and hand).
2. Other-finger contact voxels are grouped into clusters by 26-connectivity; clusters smaller than
   ``min_cluster`` voxels are dropped.
3. The thumb contact is the mean thumb voxel t with mean normal n_t; a cluster c has mean point p_c and
   mean normal n_c. Contact forces push into the object, along -n. With d = unit(p_c - t):
   cos theta_1 = (-n_t) . d and cos theta_2 = (-n_c) . (-d). The pair is in force closure with friction
   mu when both angles are inside the friction cone: min(cos theta_1, cos theta_2) >= cos(atan mu)
   (0.707 for mu = 1).
4. Score Q = max over clusters of min(cos theta_1, cos theta_2) (failing clusters included, as the
   official code). Kept contacts = the union of the clusters that pass the cone test. Valid (official
   rule) when the surface, other-finger and thumb sets each have at least ``min_set`` voxels and at least
   ``min_kept`` contact voxels are kept; invalid candidates rank last.

Difference from the official code: normals are oriented away from the nearest observed scene point
instead of by a consistent-tangent-plane pass flipped to mean +z (no Open3D; the scene points are at
hand at inference, and the rule also holds for contacts on the sides of an object).
"""

import dataclasses
import hashlib
import threading
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.ibs.encoding import grid_of, ibs_point_sets
from cadgrasp.ibs.frame import ibs_to_table, table_to_ibs
from cadgrasp.structures import IBSCandidate, SparseIBS


@dataclass(frozen=True)
class FCConfig:
    mu: float = 1.0
    normal_radius: float = 2.0
    """Neighbourhood radius for normals [voxels]."""
    min_set: int = 5
    """Each of surface / other / thumb needs this many voxels (official: 5)."""
    min_kept: int = 10
    """Kept (passing-cluster) contact voxels needed (official release: >= 10)."""
    min_cluster: int = 1
    """Clusters smaller than this are ignored (official DBSCAN min_samples = 1)."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mu) and self.mu >= 0):
            raise ConfigError("FCConfig", "mu", self.mu, "must be a finite friction coefficient >= 0")
        if not self.normal_radius > 0:
            raise ConfigError("FCConfig", "normal_radius", self.normal_radius, "must be > 0 [voxels]")
        for name in ("min_set", "min_kept", "min_cluster"):
            if getattr(self, name) < 0:
                raise ConfigError("FCConfig", name, getattr(self, name), "must be >= 0")

    @property
    def cos_cone(self) -> float:
        return float(np.cos(np.arctan(self.mu)))


@dataclass
class FCScore:
    score: float
    """Q in [-1, 1]; -inf when invalid."""
    valid: bool
    force_closure: bool
    """Q >= cos(atan mu)."""
    n_thumb: int
    n_clusters: int
    best_cluster: int = -1
    kept_other: np.ndarray | None = None
    """Flat voxel indices of the other-finger contacts in passing clusters."""


def pca_normals(query: np.ndarray, surface: np.ndarray, radius: float, k: int = 64) -> np.ndarray:
    """Unit normals (Q, 3) at query points from the local covariance of surface points within radius."""
    tree = cKDTree(surface)
    d, idx = tree.query(query, k=min(k, len(surface)), distance_upper_bound=radius)
    d, idx = np.atleast_2d(d), np.atleast_2d(idx)
    ok = np.isfinite(d)
    nb = surface[np.where(ok, idx, 0)]  # (Q, k, 3)
    w = ok[..., None].astype(float)
    cnt = np.maximum(w.sum(1), 1)
    mean = (nb * w).sum(1) / cnt
    c = (nb - mean[:, None]) * w
    # einsum, not the 6x faster batched matmul: the smallest eigenvector of a nearly line-like neighbourhood is
    # ill-conditioned, and the matmul's rounding flipped the force-closure verdict of 13 of 60 test views
    cov = np.einsum("qki,qkj->qij", c, c) / cnt[..., None]
    _, vec = np.linalg.eigh(cov)
    return vec[..., 0]  # smallest eigenvalue


_SCENE_TREE: tuple[bytes, cKDTree] | None = None
"""The last scene cloud's KD-tree, by content: the m candidates of a view share one cloud (40,000 points, ~15 ms
a tree), and their contacts are oriented against it clusters times per candidate."""


_SCENE_TREE_LOCK = threading.Lock()


def scene_tree(points_table: np.ndarray) -> cKDTree:
    """A KD-tree over the scene points (N, 3) [m, table frame], reused while the same cloud comes back (one
    build when several threads score candidates of one cloud at once)."""
    global _SCENE_TREE
    pts = np.ascontiguousarray(points_table, dtype=np.float64)
    key = hashlib.blake2b(pts.tobytes(), digest_size=16).digest() + repr(pts.shape).encode()
    with _SCENE_TREE_LOCK:
        if _SCENE_TREE is None or _SCENE_TREE[0] != key:
            _SCENE_TREE = (key, cKDTree(pts))
        return _SCENE_TREE[1]


def orient_towards_hand(
    points_ibs: np.ndarray, normals: np.ndarray, scene_points_table: np.ndarray, T_table_ibs: np.ndarray
) -> np.ndarray:
    """Normals (Q, 3) at ``points_ibs`` (IBS frame) flipped to point away from the nearest scene point, found in the
    table frame in the cloud's cached tree (``scene_tree``: one per cloud, whichever IBS frame asks)."""
    T = np.asarray(T_table_ibs, dtype=np.float64)
    tree = scene_tree(scene_points_table)
    _, j = tree.query(ibs_to_table(points_ibs, T), k=1)
    away = points_ibs - table_to_ibs(tree.data[j], T)
    return np.where(((normals * away).sum(1) < 0)[:, None], -normals, normals)


def other_clusters(ibs: SparseIBS) -> list[np.ndarray]:
    """Other-finger contact voxels (flat indices) grouped by 26-connectivity."""
    g = grid_of(ibs)
    R = g.resolution
    vol = np.zeros(g.num_voxels, dtype=bool)
    vol[ibs.other] = True
    lab, n = ndimage.label(vol.reshape(R, R, R), structure=np.ones((3, 3, 3), dtype=bool))
    lab = lab.reshape(-1)
    return [np.flatnonzero(lab == k) for k in range(1, n + 1)]


def force_closure_score(ibs: SparseIBS, scene_points_table: np.ndarray, config: FCConfig | None = None) -> FCScore:
    """Score one IBS against the observed scene points (table frame), see the module docstring."""
    cfg = config or FCConfig()
    g = grid_of(ibs)
    sets = ibs_point_sets(ibs)
    clusters = [c for c in other_clusters(ibs) if len(c) >= cfg.min_cluster]
    n_thumb = len(ibs.thumb)
    if min(len(ibs.occupancy), len(ibs.other), n_thumb) < cfg.min_set or not clusters:
        return FCScore(-np.inf, False, False, n_thumb, len(clusters), kept_other=np.zeros(0, np.int64))
    radius = cfg.normal_radius * g.voxel_m + 1e-9
    # the normals of the thumb and every cluster in one pass: one surface tree, one scene query (a normal
    # depends only on its own point, so this is what one pass per set gave)
    sizes = [len(ibs.thumb)] + [len(c) for c in clusters]
    p_all = g.centre_of(np.concatenate([ibs.thumb, *clusters]))  # IBS frame
    n_all = orient_towards_hand(p_all, pca_normals(p_all, sets["surface"], radius), scene_points_table, ibs.T_table_ibs)
    bounds = np.cumsum([0, *sizes])

    def mean_normal(k: int) -> tuple[np.ndarray, np.ndarray]:
        """Mean point and unit mean normal of set k (0: the thumb, k: cluster k - 1)."""
        p, n = p_all[bounds[k] : bounds[k + 1]], n_all[bounds[k] : bounds[k + 1]]
        m = n.mean(0)
        return p.mean(0), m / (np.linalg.norm(m) + 1e-12)

    t, n_t = mean_normal(0)
    best, best_k, kept = -np.inf, -1, []
    for k, c in enumerate(clusters):
        p_c, n_c = mean_normal(k + 1)
        d = p_c - t
        d /= np.linalg.norm(d) + 1e-12
        q = min(float(-n_t @ d), float(-n_c @ -d))
        if q >= cfg.cos_cone:
            kept.append(c)
        if q > best:
            best, best_k = q, k
    kept_other = np.concatenate(kept) if kept else np.zeros(0, np.int64)
    valid = len(kept_other) >= cfg.min_kept
    return FCScore(best, valid, best >= cfg.cos_cone, n_thumb, len(clusters), best_k, kept_other)


def rank_candidates(
    candidates: list[SparseIBS], scene_points_table: np.ndarray, config: FCConfig | None = None
) -> tuple[list[int], list[FCScore]]:
    """Candidate indices sorted by force-closure score (best first; invalid last), and the scores."""
    scores = [force_closure_score(c, scene_points_table, config) for c in candidates]
    order = sorted(range(len(candidates)), key=lambda i: -scores[i].score if scores[i].valid else np.inf)
    return order, scores


def score_candidate(candidate: IBSCandidate, config: FCConfig | None = None) -> IBSCandidate:
    """The candidate with its force-closure fields filled, scored against its own cloud."""
    if not len(candidate.cloud):
        raise InputError(
            "IBS candidate has an empty cloud: the force-closure filter orients normals against it; pass the "
            "observation's points (table frame)"
        )
    fc = force_closure_score(candidate.ibs, candidate.cloud, config)
    return dataclasses.replace(
        candidate,
        kept_other=fc.kept_other,
        kept_thumb=np.asarray(candidate.ibs.thumb, dtype=np.int64).copy(),
        fc_score=float(fc.score),
        valid=bool(fc.valid),
    )
