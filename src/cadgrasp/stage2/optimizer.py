"""Stage 2: optimize wrist pose and joints of any registered hand against sparse IBS.

Variables per particle, in the IBS frame: the palm translation (3), a 6-D rotation (6) and the joints
(J). The palm frame makes this hand-agnostic (for LEAP palm and root share their rotation, so this is the
official parameterization up to the palm-centre offset). Initialization: the palm 0.2 m behind the grasp
point along the IBS +z axis, palm facing it, perturbed by N(0, 1 cm) translation (clipped at 3 cm) and
N(0, 10/3 deg) rotations (clipped at 10 deg) about the IBS origin; joints at the hand's open pose.

Optimizer (official default): AdamW (weight decay 0.01) on scaled parameters (w_t t, w_r r6, w_j q); the
first half of the iterations with (1, 0.6, 0.35), the second with (2, 0.25, 0.3) and a fresh AdamW and
StepLR (lr 5e-3, x0.9 every 20 steps); 100 iterations; k = 5 particles per IBS, all IBS of a batch at once.
Per IBS the particle with the lowest final energy wins (NaN/inf count as 1e10). No clamping, pre-grasp or
squeeze here: the evaluator adds those.

Terms beyond the official energies (each weight 0 turns it off): ``EnergyWeights.table``, hand surface points
below the table plane raised by ``OptimizerConfig.table_margin_m`` pay their summed depth, the table plane being
z = 0 of each IBS's ``T_table_ibs``; ``EnergyWeights.observed``, for IBS whose inputs carry observed-cloud points,
hand surface points within ``OptimizerConfig.observed_shell_m`` behind that surface pay their summed depth. A third
term, on by default for LEAP: ``EnergyWeights.rotation``, the wrist-rotation prior 1 - cos(angle of the palm from the
IBS frame's rotation), the wrist the IBS was made for (``ROTATION_PRIOR_WEIGHTS``).

Two more, on by default, for the judge's grasp-pose checks (penetration over 2 mm, fingers crossed by over 1 mm):
``EnergyWeights.self_cover``, the fingers' self-penetration on the cover, in every step; and a settling phase
(``SettleConfig``) after the official two, in which the joints open the fingers to a millimetre outside the IBS.
:func:`optimizer_before` gives the optimizer without them (docs/optimize.md, "Collision-aware defaults").

Speed (results unchanged up to float rounding): the palm pose, level-by-level FK and point transport as one
autograd node with a written-out backward (``hand_points``), KD-tree nearest IBS points on CPU (each distinct point
once, the search shared with a helper thread: ``OptimizerConfig.search_threads``), per-particle inputs repeated
once per run, and one torch thread for small batches (``OptimizerConfig.threads``). One approximation, not
official: while optimizing, the penetration terms count only hand points within ``OptimizerConfig.nearest_radius_m``
(3 cm) of the IBS (a bounded search, 2x cheaper); the final energies that rank the particles count every point
(docs/optimize.md, "Speed").
"""

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from cadgrasp.configs import LEGACY, check_fields
from cadgrasp.errors import ConfigError
from cadgrasp.geometry.rot6d import matrix_to_rot6d, rot6d_to_matrix
from cadgrasp.geometry.sampling import euler_zyx_to_matrix_torch, farthest_point_sampling
from cadgrasp.kinematics.energies import joint_limit_energy, self_penetration_energy
from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.kinematics.point_sets import sample_hand_point_sets
from cadgrasp.kinematics.registry import get_hand
from cadgrasp.kinematics.self_contact import (
    cover_growth,
    link_polytopes,
    onto_cover,
    self_penetration_energy_exact,
)
from cadgrasp.stage2.adamw import StepAdamW
from cadgrasp.stage2.energies import (
    contact_energy,
    ibs_penetration_energy,
    ibs_shortfall_energy,
    observed_penetration_energy,
    rotation_prior_energy,
    table_penetration_energy,
)
from cadgrasp.stage2.fast_fk import LevelFK, PointCarrier
from cadgrasp.stage2.hand_points import HandPoints
from cadgrasp.stage2.inputs import IBSInputs
from cadgrasp.structures import GraspSet
from cadgrasp.threads import share_out, torch_threads


@dataclass(frozen=True)
class EnergyWeights:
    joint: float = 5.0
    self_penetration: float = 1.0
    penetration: float = 1000.0
    """IBS penetration (mean depth [m] of the hand surface points on the object side of the IBS), official 1000.
    3000 cut the oracle's penetration (data/test, mean 5.9 -> 4.4 mm) but not its failures (docs/optimize.md)."""
    contact: float = 1.0
    """Scale of the three contact terms (``contact_other``, ``contact_fingers``, ``contact_thumb``); official 1."""
    contact_other: float = 80.0
    contact_fingers: float = 2.0
    contact_thumb: float = 100.0
    table: float = 100.0
    """Table penetration (summed depth [m] of the hand surface points below the table plane raised by
    ``OptimizerConfig.table_margin_m``): not an official term; 0 gives the official energies. A sum, not the IBS
    term's mean: one fingertip under the table (a few of 1,500 points) fails the evaluator's pre-grasp check
    and must not be diluted away."""
    observed: float = 0.0
    """Observed-surface penetration (summed depth [m] of hand surface points within
    ``OptimizerConfig.observed_shell_m`` behind the observed cloud's surface, for candidates that carry a
    viewpoint): not an official term, off by default. On bench main 30 cut the hands' penetration from 13.6 to
    5.3 mm (mean) but not their success (docs/optimize.md)."""
    rotation: float | None = None
    """Wrist-rotation prior: 1 - cos of the palm's angle from the IBS frame's rotation (the wrist rotation stage 1
    conditioned the IBS on), per particle; not an official term (the official code has such a regularizer at weight
    0; 0 gives the official energies). None (none): the hand's default, ``ROTATION_PRIOR_WEIGHTS`` (30 for LEAP, 0 for
    other hands: the IBS frames carry LEAP's wrist). 30 was the best of 3-100 on data/train (oracle 82.8 -> 89.6 %
    protocol, 77.8 -> 85.9 % strict); on data/test (protocol / strict) LEAP's oracle went from 86.0 / 79.8 % to
    90.9 / 83.1 % at seed 0 (89.6 / 84.5 % the mean of three seeds with it), Allegro's from 76.4 / 67.4 % to 72.7 /
    62.3 % (docs/optimize.md)."""

    self_cover: float = field(default=10.0, metadata={LEGACY: 0.0})
    """Self-penetration on the hand's cover (``kinematics.self_contact``: summed depth [m] of cover probe points
    inside the cover of another finger or the palm, 1 mm margin), the geometry the judge's self-collision check
    measures on; the keypoint spheres of ``self_penetration`` miss most crossings (the official optimizer's grasps
    from ground-truth IBS cross two fingers by a median 15 mm). Not an official term (0: the official energies)."""

    def __post_init__(self) -> None:
        for k, v in self.__dict__.items():
            if k == "rotation" and v is None:
                continue
            if not np.isfinite(v) or v < 0:
                raise ConfigError("EnergyWeights", k, v, "must be finite and >= 0")

    def for_hand(self, hand: str) -> "EnergyWeights":
        """These weights with ``rotation`` = None resolved to ``hand``'s default (:data:`ROTATION_PRIOR_WEIGHTS`)."""
        if self.rotation is not None:
            return self
        return dataclasses.replace(self, rotation=ROTATION_PRIOR_WEIGHTS.get(hand, 0.0))


ROTATION_PRIOR_WEIGHTS: dict[str, float] = {"leap": 30.0}
"""``EnergyWeights.rotation`` of each hand when it is None (other hands: 0). The prior pulls the palm towards the IBS
frame's rotation, which is the wrist of the hand stage 1 and the datasets were made with: LEAP's. For another hand
that is a wrist it was not made for: Allegro on data/test's LEAP IBS (seed 0) 72.7 % protocol / 62.3 % strict with
weight 30, 76.4 % / 67.4 % with 0 (docs/optimize.md, "The wrist-rotation prior")."""


@dataclass(frozen=True)
class SettleConfig:
    """A last phase that settles the hand's fingers just outside the IBS, after the official two.

    The official penetration term is a mean over 1,500 hand points of their depth past the IBS: a fingertip 6 mm
    into the object moves it by a few micrometres, and the contact terms pull the palmar points onto contact voxels
    5 mm wide, so the official optimizer's grasps from ground-truth IBS penetrate the complete scene by a median 5 mm
    (the judge fails beyond 2), nearly all of it at the fingertips. This phase continues from the optimized particles
    with a fresh AdamW and the penetration term as a sum with a margin: every hand point closer than ``margin_m`` to
    the IBS on the hand side, or past it, pays ``weight`` x that shortfall [m], while the contact terms keep
    ``contact_scale`` of their weight. By default only the joints move: a hand whose wrist backed off its contacts
    lost its hold (docs/optimize.md), one that opens its fingers by a millimetre is closed onto the object again by
    the evaluator's squeeze."""

    iterations: int = field(default=30, metadata={LEGACY: 0})
    """Steps of the phase (0: off, the official optimizer)."""
    margin_m: float = 0.001
    """Clearance [m] asked for between the hand's points and the IBS."""
    weight: float = 100.0
    """Weight of the summed shortfall [m]."""
    contact_scale: float = 2.0
    """The contact terms' weight in this phase relative to the main phases'."""
    lr_scale: float = 0.5
    """Learning rate relative to ``OptimizerConfig.lr``."""
    self_cover: float = 0.0
    """Weight of the cover's self-penetration term in this phase (0: ``EnergyWeights.self_cover``, the main
    phases' weight)."""
    move_wrist: bool = field(default=False, metadata={LEGACY: True})
    """Let the wrist move in this phase; False: the joints alone settle (the wrist stays where the main phases put
    it), so a hand sunk into its object opens its fingers instead of backing its palm off the contacts."""
    rank_weight: float = field(default=0.0, metadata={LEGACY: 0.0})
    """Weight of this phase's summed shortfall [m] (from ``margin_m`` outside the IBS) in the final energy that ranks
    each IBS's particles (0: the main phases' total alone, as the official optimizer). Off by default: on three
    validation splits of data/train (179 grasps, every particle simulated) weight 100 moved strict successes from
    68.7 to 72.1 % and protocol from 89.9 to 88.3 %, within the seed noise, and not on the third split alone
    (docs/optimize.md). The shortfall is reported per particle either way (``OptimizationResult.all_terms``) when
    the phase runs, for a learned choice among the particles."""

    def __post_init__(self) -> None:
        check_fields(self, "int >= 0", "iterations")
        check_fields(self, ">= 0", "margin_m", "weight", "contact_scale", "lr_scale", "self_cover", "rank_weight")


@dataclass(frozen=True)
class OptimizerConfig:
    iterations: int = 100
    """Gradient steps per IBS (the official 100), split into the two phases below."""
    lr: float = 5e-3
    """AdamW learning rate of both phases (each phase restarts it; the official 5e-3)."""
    lr_step: int = 20
    """StepLR period [iterations]: the rate is multiplied by ``lr_decay`` every this many (official 20)."""
    lr_decay: float = 0.9
    particles: int = 5
    """k trials per IBS."""
    phase_scales: tuple[tuple[float, float, float], ...] = ((1.0, 0.6, 0.35), (2.0, 0.25, 0.3))
    """(translation, rotation, joints) parameter scales of each phase (equal parts of the iterations)."""
    init_distance_m: float = 0.2
    init_trans_sigma_m: float = 0.01
    init_trans_clip_m: float = 0.03
    init_rot_sigma_deg: float = 10.0 / 3.0
    init_rot_clip_deg: float = 10.0
    weights: EnergyWeights = field(default_factory=EnergyWeights)
    decomposition: bool = True
    """False (ablation): one contact class; all palmar points match all contacts."""
    table_margin_m: float = 0.005
    """Height [m] above the table top below which a hand surface point pays the table term: the evaluator's
    pre-grasp (fingers opened 2.5 cm, wrist backed off) must clear the table, not only the grasp."""
    observed_shell_m: float = 0.01
    """Thickness [m] of the shell behind an observed surface in which hand points count as inside the object
    (deeper ones are taken to be in the surface's shadow, e.g. a finger round the back of an object)."""
    surface_points: int = 1500
    """Hand surface points for the penetration term (FPS of the collision-surface samples)."""
    cover_surface: bool = field(default=False, metadata={LEGACY: False})
    """Sample the penetration term's surface points on the hand's cover (``kinematics.cover``: the collision geoms
    grown to contain the visual meshes, what the judge's penetration check measures on) instead of the collision
    geometry alone. Off by default: on three validation splits of data/train no gain beyond noise, and worse on the
    bundled box (docs/optimize.md, "The cover's surface")."""
    cover_contacts: bool = field(default=False, metadata={LEGACY: False})
    """Move the contact terms' palmar points along their normals onto the hand's cover (``kinematics.self_contact.
    onto_cover``: where the collision geometry leaves the visual mesh outside, as on LEAP's fingertip pads by up to 3
    mm), so that the pads the contact terms place on the IBS are the ones the judge measures; with
    ``cover_surface`` the penetration term reads the same geometry. Off by default: with ``cover_surface`` no better
    than it alone on a validation split (docs/optimize.md, "The cover's surface")."""
    settle: SettleConfig = field(default_factory=SettleConfig)
    """The settling phase after the official two (``SettleConfig``; ``iterations`` 0: the official optimizer)."""
    nearest_refresh: int = 4
    """Recompute each hand point's nearest IBS point every this many iterations (1 = every step); it moves
    little between steps and the search is the costliest part. The final ranking always uses fresh ones."""
    nearest_radius_m: float | None = 0.03
    """While optimizing, the penetration terms (IBS, observed surface) count only hand points with an IBS (scene)
    point within this distance [m], found by a search bounded there; the final energies that rank the particles
    count every point. The hand starts 0.2 m back and most of its points stay centimetres from the IBS, where an
    unbounded search visits most of the tree (0.22-0.26 against 0.13-0.14 s per IBS); a point on the object side
    of the IBS farther than this is not pushed back. None: every search unbounded (the official energies)."""
    threads: int | None = None
    """torch intra-op threads while optimizing (restored afterwards). None: one thread for small batches (at
    most ``small_batch`` particles in all), whose many small ops only pay the threads' synchronization (on a
    busy 2-core machine 2 threads made one IBS 3-10x slower), else torch's current setting."""
    small_batch: int = 40
    search_threads: int | None = None
    """Threads of the CPU nearest-point search (KD-tree queries run outside Python's lock, so a helper thread
    searches part of the hand points while the optimizing thread searches the rest). None: as many as torch's
    intra-op threads when ``optimize`` is called, before the small-batch rule above sets one (``cadgrasp
    predict``: one per core; ``bench main``'s one-thread workers: 1). The results do not depend on it."""
    seed: int = 0
    """Seed of the particles' initial perturbations and the hand surface-point sample. Results are deterministic
    for one seed; across seeds the oracle's success moves by a few points on a few hundred grasps
    (docs/optimize.md, "How much of a difference is noise"), which bounds what one run can show."""

    def __post_init__(self) -> None:
        for name in ("threads", "search_threads"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ConfigError("OptimizerConfig", name, getattr(self, name), "must be >= 1 or None")
        if self.nearest_radius_m is not None and not (np.isfinite(self.nearest_radius_m) and self.nearest_radius_m > 0):
            raise ConfigError("OptimizerConfig", "nearest_radius_m", self.nearest_radius_m, "must be > 0 [m] or None")
        check_fields(self, "int >= 1", "iterations", "particles", "lr_step", "surface_points", "nearest_refresh")
        check_fields(self, "> 0", "lr")
        if not (np.isfinite(self.observed_shell_m) and 0 < self.observed_shell_m <= 0.1):
            raise ConfigError("OptimizerConfig", "observed_shell_m", self.observed_shell_m, "must be in (0, 0.1] m")
        if not (np.isfinite(self.table_margin_m) and 0 <= self.table_margin_m < 0.05):
            raise ConfigError("OptimizerConfig", "table_margin_m", self.table_margin_m, "must be in [0, 0.05) m")


def optimizer_before(config: "OptimizerConfig | None" = None) -> "OptimizerConfig":
    """``config`` (default: the defaults) without the collision-aware terms that came with the judge's grasp-pose
    checks: no cover self-penetration (``EnergyWeights.self_cover`` 0) and no settling phase (``SettleConfig``
    iterations 0), the optimizer every figure before them was measured with."""
    c = config or OptimizerConfig()
    return dataclasses.replace(
        c, weights=dataclasses.replace(c.weights, self_cover=0.0), settle=dataclasses.replace(c.settle, iterations=0)
    )


@dataclass
class OptimizationResult:
    grasps: GraspSet
    """The best particle per IBS, in the table frame."""
    energy: np.ndarray
    """(I,) final total energy of the chosen particle."""
    terms: dict[str, np.ndarray]
    """Per energy term, (I,) for the chosen particle."""
    all_energy: np.ndarray
    """(I, k) final energies of every particle."""
    seconds: float
    particles: GraspSet | None = None
    """Every particle's grasp, IBS-major (I x k: particle j of IBS i is row i * k + j), in the table frame; scores
    are minus the final energies."""
    all_terms: dict[str, np.ndarray] = field(default_factory=dict)
    """Per energy term, (I, k) for every particle."""
    chosen: np.ndarray | None = None
    """(I,) int64: which particle of each IBS ``grasps`` holds (the lowest final energy, NaN counted as 1e10)."""


class IBSGraspOptimizer:
    """Optimizes one hand against batches of IBS (see module docstring)."""

    fused_points = True
    """The hand points by ``HandPoints`` (one autograd node); False: by ``rot6d_to_matrix`` + ``LevelFK`` +
    ``PointCarrier`` on autograd, the reference the tests compare it with."""

    def __init__(self, hand: str, config: OptimizerConfig | None = None, device: str | torch.device = "cpu") -> None:
        cfg = config or OptimizerConfig()
        self.cfg = cfg = dataclasses.replace(cfg, weights=cfg.weights.for_hand(hand))  # a number from here on
        self.device = torch.device(device)
        self.spec = get_hand(hand)
        self.hand = HandModel(self.spec, device=self.device, dtype=torch.float32)
        self.point_sets = ps = sample_hand_point_sets(self.hand)
        surf_pts, surf_link = ps.surface_points, ps.surface_link
        if cfg.cover_surface:  # the cover's hull vertices and face centres join the collision-surface samples
            cover = link_polytopes(self.hand, exact=True)
            surf_pts = torch.cat([surf_pts, cover.points.to(surf_pts.dtype)])
            surf_link = torch.cat([surf_link, cover.point_link])
        fps = farthest_point_sampling(surf_pts.cpu(), cfg.surface_points, cfg.seed).to(self.device)
        self.surf_pts, self.surf_link = surf_pts[fps], surf_link[fps]
        # Contact points: palmar points of every finger link but each chain's first (the knuckle), as the
        # official LEAP meta (pip, dip, fingertip; thumb_dip, thumb_fingertip).
        knuckles = {chain[0] for chain in self.spec.finger_chains} | {self.spec.thumb_links[0]}
        thumb = torch.tensor(
            [self.hand.link_index(n) for n in self.spec.thumb_links if n not in knuckles], device=self.device
        )
        fingers = torch.tensor(
            [self.hand.link_index(n) for n in self.spec.finger_links if n not in knuckles], device=self.device
        )
        pal_t = ps.palmar_mask & torch.isin(ps.surface_link, thumb)
        pal_f = ps.palmar_mask & torch.isin(ps.surface_link, fingers)
        palmar = ps.surface_points
        if cfg.cover_contacts:
            polys, grown = link_polytopes(self.hand, True), cover_growth(self.hand)
            palmar = onto_cover(ps.surface_points, ps.surface_normals, ps.surface_link, polys, grown)
        self.thumb_pts, self.thumb_link = palmar[pal_t], ps.surface_link[pal_t]
        self.finger_pts, self.finger_link = palmar[pal_f], ps.surface_link[pal_f]
        self.kp, self.kp_r, self.kp_link = ps.keypoints, ps.keypoint_radius, ps.keypoint_link
        self.kp_pairs = ps.keypoint_pairs(self.hand)
        self.T_palm_root = torch.linalg.inv(self.hand.T_root_palm)
        self._rep_cache: tuple | None = None
        self._search_threads = 1  # set by each optimize call
        self._fk = LevelFK(self.hand)
        sets = [(self.kp, self.kp_link), (self.finger_pts, self.finger_link), (self.thumb_pts, self.thumb_link)]
        if cfg.weights.penetration > 0 or cfg.weights.table > 0 or cfg.weights.observed > 0:
            sets.append((self.surf_pts, self.surf_link))
        self._carry = PointCarrier(sets)
        self._cover = link_polytopes(self.hand) if cfg.weights.self_cover > 0 or cfg.settle.self_cover > 0 else None
        self._points = HandPoints(self._fk, self._carry, self.T_palm_root)
        self._bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], device=self.device)

    def _energies(
        self,
        t: torch.Tensor,
        r6: torch.Tensor,
        q: torch.Tensor,
        inp: IBSInputs,
        rep: torch.Tensor,
        step: int | None = None,
        settle: SettleConfig | None = None,
        rank: SettleConfig | None = None,
    ) -> dict[str, torch.Tensor]:
        """Energy terms and their weighted ``total`` (B,) of B particles; ``settle``: in the settling phase;
        ``rank``: the final ranking energies, with that settling phase's shortfall as the term ``shortfall``
        (weighted in ``total`` by its ``rank_weight``)."""
        B = t.shape[0]
        r = self._rep_inputs(inp, rep)
        if self.fused_points:
            keypoints, fingers, thumb, *rest = torch.split(self._points(t, r6, q), self._carry.sizes, 1)
        else:
            T_palm = torch.cat([torch.cat([rot6d_to_matrix(r6), t.unsqueeze(-1)], -1), self._bottom.expand(B, 1, 4)], 1)
            keypoints, fingers, thumb, *rest = self._carry(self._fk(q, T_palm @ self.T_palm_root))
        w = self.cfg.weights
        e = {
            "joint": joint_limit_energy(q, self.hand.q_lower, self.hand.q_upper),
            "self_penetration": self_penetration_energy(keypoints, self.kp_r, self.kp_pairs),
        }
        w_cover = w.self_cover if settle is None or settle.self_cover == 0 else settle.self_cover
        if self._cover is not None and w_cover > 0:  # link poses in the palm frame: independent of the wrist
            poses = self._fk(q, self.T_palm_root.expand(B, 4, 4))
            e["self_cover"] = self_penetration_energy_exact(poses, self._cover, margin_m=0.001)
        hand_surface = rest[0] if rest else None
        fresh = step is None or step % self.cfg.nearest_refresh == 0
        bound = None if step is None else self.cfg.nearest_radius_m  # the final ranking searches everything
        if w.rotation > 0:
            e["rotation"] = rotation_prior_energy(r6)
        if w.table > 0:
            e["table"] = table_penetration_energy(hand_surface, r["plane_n"], r["plane_d"], self.cfg.table_margin_m)
        if w.observed > 0 and inp.scene is not None:
            j, near = self._nearest("scene", hand_surface, inp.scene, r["scene"], rep, fresh, inp.scene_normals, bound)
            e["observed"] = r["has_scene"] * observed_penetration_energy(
                hand_surface, r["scene"], r["scene_normals"], self.cfg.observed_shell_m, j, near=near
            )
        if w.penetration > 0 or settle is not None or rank is not None:
            j, near = self._nearest("ibs", hand_surface, inp.surface, r["surface"], rep, fresh, inp.normals, bound)
            if w.penetration > 0 or settle is not None:
                e["penetration"] = ibs_penetration_energy(hand_surface, r["surface"], r["normals"], j, near)
            if settle is not None:
                e["settle"] = ibs_shortfall_energy(hand_surface, r["surface"], r["normals"], settle.margin_m, j, near)
            if rank is not None:
                e["shortfall"] = ibs_shortfall_energy(hand_surface, r["surface"], r["normals"], rank.margin_m, j, near)
        other, thumb_c = r["other"], r["thumb"]
        if self.cfg.decomposition:
            e["contact"] = contact_energy(
                fingers, other, thumb, thumb_c, w.contact_other, w.contact_fingers, w.contact_thumb
            )
        else:  # one contact class: any palmar point may serve any contact
            both_pts = torch.cat([fingers, thumb], 1)
            both_c = torch.cat([other, thumb_c], 1)
            e["contact"] = contact_energy(
                both_pts, both_c, both_pts[:, :1], both_c[:, :1], w.contact_other, w.contact_fingers, 0.0
            )
        contact_w = w.contact * (1.0 if settle is None else settle.contact_scale)
        e["total"] = (
            w.joint * e["joint"]
            + w.self_penetration * e["self_penetration"]
            + w.penetration * e.get("penetration", torch.zeros_like(e["joint"]))
            + contact_w * e["contact"]
        )
        if settle is not None:
            e["total"] = e["total"] + settle.weight * e["settle"]
        if rank is not None and rank.rank_weight > 0:
            e["total"] = e["total"] + rank.rank_weight * e["shortfall"]
        for name in ("table", "observed", "rotation"):
            if name in e:
                e["total"] = e["total"] + getattr(w, name) * e[name]
        if "self_cover" in e:
            e["total"] = e["total"] + w_cover * e["self_cover"]

        return e

    def _rep_inputs(self, inp: IBSInputs, rep: torch.Tensor) -> dict[str, torch.Tensor]:
        """IBS inputs repeated per particle, made once per run: surface, normals, other, thumb; the table plane in
        each IBS frame (``plane_n`` (B, 3), ``plane_d`` (B,) [m]: a point's height above the table top is n . p + d,
        row 2 of T_table_ibs); with observed-cloud points, ``scene``, ``scene_normals`` and ``has_scene`` (B,)."""
        key = (id(inp), id(rep))
        if self._rep_cache is None or self._rep_cache[0] != key:
            plane = torch.as_tensor(np.asarray(inp.T_table_ibs)[:, 2], dtype=torch.float32, device=self.device)
            r = {"surface": inp.surface, "normals": inp.normals, "other": inp.other, "thumb": inp.thumb}
            r |= {"plane_n": plane[:, :3], "plane_d": plane[:, 3]}
            if inp.scene is not None:
                assert inp.scene_normals is not None and inp.has_scene is not None
                r |= {"scene": inp.scene, "scene_normals": inp.scene_normals, "has_scene": inp.has_scene.float()}
            self._rep_cache = (key, {k: v[rep] for k, v in r.items()})
        return self._rep_cache[1]

    def _nearest(
        self,
        name: str,
        hand_surface: torch.Tensor,
        points: torch.Tensor,
        points_rep: torch.Tensor,
        rep: torch.Tensor,
        fresh: bool,
        normals: torch.Tensor | None = None,
        bound_m: float | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, N) index of the nearest of ``points`` (I, M, 3; ``points_rep`` (B, M, 3) repeated per particle) for
        every hand surface point, recomputed when ``fresh`` (or never computed in this run), else the last one;
        with ``bound_m`` [m] only within that distance, and (B, N) bool ``near`` marks the points that have one
        there (their index is exact; the others' is 0), else ``near`` is None (every index exact).

        On CPU one KD-tree per IBS (``name`` keys the trees, built once per run): it wins at every batch size (one
        IBS, k = 5: 3.7 ms against 11 ms for cdist + min); on GPUs brute force. The trees hold each distinct
        (point, normal) pair once (``normals`` (I, M, 3), the attribute the energy reads at the nearest point):
        stage 2 draws its 1,024 IBS points with replacement from the IBS voxels, and a smaller tree answers the same
        point (same position and normal) faster."""
        last = self._j.get(name)
        if not fresh and last is not None:
            return last
        bound = np.inf if bound_m is None else float(bound_m)
        if self.device.type != "cpu":
            with torch.no_grad():
                d, j = torch.cdist(hand_surface, points_rep).min(-1)
                near = d <= bound
        else:
            if name not in self._trees:
                self._trees[name] = [
                    _distinct_tree(points[i], None if normals is None else normals[i]) for i in range(points.shape[0])
                ]
            pts = hand_surface.detach().numpy()
            rep_np = rep.cpu().numpy()
            idx = np.zeros(pts.shape[:2], dtype=np.int64)
            near_np = np.zeros(pts.shape[:2], dtype=bool)
            for i, (tree, first) in enumerate(self._trees[name]):
                rows = np.flatnonzero(rep_np == i)
                if len(rows):
                    d, k = _query(tree, pts[rows].reshape(-1, 3), bound, self._search_threads)
                    found = np.isfinite(d)  # all of them for an unbounded search
                    idx[rows] = np.where(found, first[np.minimum(k, len(first) - 1)], 0).reshape(len(rows), -1)
                    near_np[rows] = found.reshape(len(rows), -1)
            j, near = torch.as_tensor(idx), torch.as_tensor(near_np)
        out = (j, None if bound_m is None else near)
        self._j[name] = out
        return out

    def _init(self, n_ibs: int, k: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        cfg, B = self.cfg, n_ibs * k
        dt = (
            torch.randn(B, 3, generator=gen)
            .mul(cfg.init_trans_sigma_m)
            .clamp(-cfg.init_trans_clip_m, cfg.init_trans_clip_m)
        )
        da = (
            torch.randn(B, 3, generator=gen)
            .mul(np.deg2rad(cfg.init_rot_sigma_deg))
            .clamp(-np.deg2rad(cfg.init_rot_clip_deg), np.deg2rad(cfg.init_rot_clip_deg))
        )
        R = euler_zyx_to_matrix_torch(da)  # perturbation about the IBS origin, left-multiplied
        t0 = torch.tensor([0.0, 0.0, cfg.init_distance_m]).expand(B, 3)
        t = (R @ t0.unsqueeze(-1)).squeeze(-1) + dt
        q = self.hand.default_q(B).cpu()
        return t.to(self.device), matrix_to_rot6d(R).to(self.device), q.to(self.device)

    def _descend(
        self,
        x: list[torch.Tensor],
        scales: tuple[float, float, float],
        lr: float,
        steps: range,
        inp: IBSInputs,
        rep: torch.Tensor,
        settle: SettleConfig | None = None,
        moves: tuple[bool, bool, bool] = (True, True, True),
    ) -> list[torch.Tensor]:
        """One phase: a fresh AdamW over the scaled parameters [t, r6, q] (those ``moves`` frees) for ``steps``
        (the step numbers pace the nearest-point refresh); returns the parameters, unscaled and detached."""
        cfg = self.cfg
        params = [(xi * s).detach().requires_grad_(m) for xi, s, m in zip(x, scales, moves)]
        free = [p for p in params if p.requires_grad]
        # torch.optim.AdamW(foreach=True) + StepLR, step for step, without torch.optim's one-off import of
        # torch._dynamo (1.5-2 s on the first call of a process; stage2/adamw.py)
        opt = StepAdamW(free, lr, cfg.lr_step, cfg.lr_decay, weight_decay=0.01)
        for it in steps:
            e = self._energies(*(p / s for p, s in zip(params, scales)), inp, rep, step=it, settle=settle)["total"]
            torch.nan_to_num(e, nan=0.0, posinf=0.0).mean().backward()
            for p in free:  # a NaN gradient must not poison the other particles
                if p.grad is not None:
                    torch.nan_to_num_(p.grad, nan=0.0, posinf=0.0, neginf=0.0)
            opt.step()
        return [(p / s).detach() for p, s in zip(params, scales)]

    def optimize(self, inp: IBSInputs, targets: list[str | None] | None = None) -> OptimizationResult:
        cfg = self.cfg
        n_ibs = inp.surface.shape[0]
        self._search_threads = cfg.search_threads or torch.get_num_threads()
        threads = cfg.threads
        if threads is None and self.device.type == "cpu" and n_ibs * cfg.particles <= cfg.small_batch:
            threads = 1
        with torch_threads(threads):
            return self._optimize(inp, targets)

    def _optimize(self, inp: IBSInputs, targets: list[str | None] | None) -> OptimizationResult:
        cfg = self.cfg
        t_start = time.perf_counter()
        n_ibs, k = inp.surface.shape[0], cfg.particles
        self._rep_cache = None
        rep = torch.arange(n_ibs, device=self.device).repeat_interleave(k)
        gen = torch.Generator().manual_seed(cfg.seed)
        x = list(self._init(n_ibs, k, gen))  # [t, r6, q]
        self._j: dict[str, torch.Tensor] = {}  # the last nearest-point indices, by point set
        self._trees: dict[str, list] = {}  # per-IBS KD-trees of the IBS / scene points, built on first use in this run
        n_phase = len(cfg.phase_scales)
        bounds = [round(cfg.iterations * i / n_phase) for i in range(n_phase + 1)]
        for ph, scales in enumerate(cfg.phase_scales):
            x = self._descend(x, scales, cfg.lr, range(bounds[ph], bounds[ph + 1]), inp, rep)
        st = cfg.settle
        if st.iterations > 0:  # the last phase's scales, a fresh AdamW; the wrist only when asked
            moves = (st.move_wrist, st.move_wrist, True)
            x = self._descend(x, cfg.phase_scales[-1], cfg.lr * st.lr_scale, range(st.iterations), inp, rep, st, moves)
        with torch.no_grad():  # step None: fresh nearest points
            e = self._energies(*x, inp, rep, rank=st if st.iterations > 0 else None)
        total = torch.nan_to_num(e["total"], nan=1e10, posinf=1e10).reshape(n_ibs, k)
        best = total.argmin(1)
        idx = torch.arange(n_ibs, device=self.device) * k + best
        every = self._grasp_set(x, rep, inp, -total.reshape(-1).cpu().numpy(), targets)
        energy = total.gather(1, best[:, None]).squeeze(1).cpu().numpy()
        all_terms = {n: v.reshape(n_ibs, k).cpu().numpy() for n, v in e.items() if n != "total"}
        terms = {n: v[np.arange(n_ibs), best.cpu().numpy()] for n, v in all_terms.items()}
        grasps = every.subset(idx.cpu().numpy())
        seconds = time.perf_counter() - t_start
        chosen = best.cpu().numpy().astype(np.int64)
        return OptimizationResult(grasps, energy, terms, total.cpu().numpy(), seconds, every, all_terms, chosen)

    def _grasp_set(
        self, x: list[torch.Tensor], rep: torch.Tensor, inp: IBSInputs, scores: np.ndarray, targets: list | None
    ) -> GraspSet:
        """The B particles' grasps [t, r6, q] (IBS frame of IBS ``rep`` (B,)) as a GraspSet in the table frame."""
        t, r6, q = x
        B = t.shape[0]
        T_palm = torch.eye(4, device=self.device).repeat(B, 1, 1)
        T_palm[:, :3, :3] = rot6d_to_matrix(r6)
        T_palm[:, :3, 3] = t
        T_ibs_root = (T_palm @ self.T_palm_root).detach().cpu().double().numpy()
        ibs = rep.cpu().numpy()
        T_table_wrist = np.asarray(inp.T_table_ibs)[ibs] @ T_ibs_root
        # re-orthonormalize (float32 rounding) so the grasp file validates
        U, _, Vt = np.linalg.svd(T_table_wrist[:, :3, :3])
        T_table_wrist[:, :3, :3] = U @ Vt
        return GraspSet(
            self.spec.name,
            self.spec.joint_names,
            T_table_wrist,
            q.detach().cpu().double().numpy(),
            scores,
            None if targets is None else [targets[i] for i in ibs],
            np.asarray(inp.T_table_ibs)[ibs, :3, 3].copy(),
        )


_MIN_SPLIT_QUERIES = 2_000
"""Fewer hand points than this per thread are searched in one piece: a hand-off costs ~0.1 ms."""


def _query(tree: Any, q: np.ndarray, bound: float, threads: int) -> tuple[np.ndarray, np.ndarray]:
    """``tree.query(q, k=1, distance_upper_bound=bound)`` for points q (n, 3), dealt out row by row to up to
    ``threads`` pieces (every t-th row: the hand's points near the IBS, the costly ones, are spread evenly), the
    first searched here, the others by helper threads at the same time (scipy's own ``workers`` starts new threads
    on every call, ~8 ms; it is used only for very large batches)."""
    if len(q) > 50_000:
        return tree.query(q, k=1, workers=-1, distance_upper_bound=bound)
    parts = max(1, min(threads, len(q) // _MIN_SPLIT_QUERIES))
    if parts == 1:
        return tree.query(q, k=1, distance_upper_bound=bound)
    pieces = share_out(lambda i, n: tree.query(q[i::n], k=1, distance_upper_bound=bound), parts)
    d, k = np.empty(len(q)), np.empty(len(q), dtype=np.intp)
    for i, (d_i, k_i) in enumerate(pieces):
        d[i::parts], k[i::parts] = d_i, k_i
    return d, k


def _distinct_tree(points: torch.Tensor, normals: torch.Tensor | None) -> tuple[Any, np.ndarray]:
    """A KD-tree of the distinct rows of ``points`` (M, 3) (with ``normals`` (M, 3): of the distinct (point,
    normal) pairs: a ``scipy.spatial.cKDTree``) and, per tree point, the index of its first occurrence in ``points``."""
    from scipy.spatial import cKDTree

    p = points.detach().cpu().numpy()
    key = p if normals is None else np.concatenate([p, normals.detach().cpu().numpy()], 1)
    _, first = np.unique(key, axis=0, return_index=True)
    first = np.sort(first)
    # unbalanced, uncompacted nodes: the hand's points lie centimetres from the IBS, and such far queries ran
    # 35 % faster in these trees (37 -> 24 ms for 10 particles); the nearest points are the same
    return cKDTree(p[first], balanced_tree=False, compact_nodes=False), first
