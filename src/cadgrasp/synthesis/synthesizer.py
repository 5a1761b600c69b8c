"""Energy-based grasp synthesis on a scene's complete geometry (known in simulation).

Per target object, a batch of B particles (palm pose + joints, table frame) is optimized with Adam on

    E = w_fc E_fc + w_dis E_dis + w_align E_align + w_pen E_pen + w_spen E_spen + w_joint E_joint

(``energies.py``): the fingertip pads of the thumb and of a random subset of the other fingers are pulled
onto the target's surface in force closure, facing it, while every hand surface point is pushed out of
every object and above the table (``scene_sdf.py``), so grasps in clutter do not pass through
neighbours. Joints are projected onto their limits after every step. Then the contact phase
(``contact.py``, ``SynthConfig.contact``) closes each active finger along its own joints until its distal
link touches the target (exact MuJoCo distance), so the stored pose touches.

Initialization, from the outside: approach directions spread uniformly over the part of the sphere
above ``min_elevation_deg``; the palm faces the object's centre (tilted by up to
``approach_jitter_deg``), rolled uniformly about its normal, ``init_gap_m`` beyond the object's extent
along that direction and shifted ``init_palm_shift_m`` against the finger direction so that curled
fingers land on the object; joints at the open pose plus uniform jitter. ``init_oversample`` x B such
poses are drawn and the B with the least scene penetration are kept (collision-aware start).

Why these choices (measured, see docs/synthesis.md): DexGraspNet's 6,000 Metropolis-annealed steps are
far beyond a CPU budget; a few hundred Adam steps from collision-aware starts, followed by simulation,
give more validated grasps per CPU-second. Weights follow DexGraspNet's ratios (1, 100, 100, 10, 1).
"""

import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch

from cadgrasp.configs import LEGACY
from cadgrasp.errors import ConfigError, InputError
from cadgrasp.geometry.rot6d import matrix_to_rot6d, rot6d_to_matrix
from cadgrasp.kinematics.energies import joint_limit_energy, self_penetration_energy
from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.kinematics.point_carrier import PointCarrier
from cadgrasp.kinematics.point_sets import sample_hand_point_sets
from cadgrasp.kinematics.registry import get_hand
from cadgrasp.kinematics.self_contact import LinkPolytopes, link_polytopes, self_penetration_energy_exact
from cadgrasp.structures import GraspSet, Scene
from cadgrasp.synthesis.contact import ContactConfig, ContactModel
from cadgrasp.synthesis.energies import (
    contact_distance_energy,
    force_closure_energy,
    pad_alignment_energy,
    penetration_energy,
)
from cadgrasp.synthesis.hand_pieces import StaticPoints, build_hand_pieces, hand_collision_points, points_in_hand
from cadgrasp.synthesis.scene_sdf import NearPairs, ScenePieces, build_scene_pieces, object_sdf, scene_penetration
from cadgrasp.threads import torch_threads


@dataclass(frozen=True)
class SynthWeights:
    force_closure: float = 1.0
    distance: float = 100.0
    alignment: float = 1.0
    penetration: float = 100.0
    """Hand surface points inside objects or below the table."""
    scene_in_hand: float = 100.0
    """Object surface points and vertices inside the hand's convex collision pieces."""
    self_penetration: float = 10.0
    joint: float = 1.0
    approach: float = 100.0
    """Hand points at the pre-grasp (backed off along palm +z) closer than the clearance to the scene."""
    self_cover: float = field(default=1000.0, metadata={LEGACY: 0.0})
    """Penetration between links of different fingers (and fingers and the palm) on geometry that covers the real
    links (``kinematics.self_contact``), what the judge's ``self_collision`` rule measures. ``self_penetration``
    above only keeps keypoint spheres apart, which lets fingers cross by 13 mm (median of the stored grasps)."""

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not np.isfinite(v) or v < 0:
                raise ConfigError("SynthWeights", k, v, "must be finite and >= 0")


@dataclass(frozen=True)
class FinalPhase:
    """A last optimizer phase that pulls the active pads onto the surface before the contact phase.

    The main phase's weights (1 : 100 : 100) leave the active fingertips a median 40 mm from the object
    (docs/synthesis.md): the distance term trades off against force closure and penetration. This phase
    continues from the optimized pose with a fresh Adam, the distance (and pad alignment) weight raised
    and the penetration weights raised with it (measured on a box: the distance weight alone x10 drove the
    fingers 2-4 mm into it), so the fingers end on the surface, not in it; force closure keeps its weight
    and matters less here: the grasp's shape was found by the main phase."""

    iterations: int = 0
    """Extra steps after ``SynthConfig.iterations`` (0: off)."""
    distance: float = 1000.0
    """Weight of the contact-distance term in this phase (main phase: ``SynthWeights.distance``)."""
    alignment: float = 10.0
    """Weight of the pad-alignment term in this phase."""
    force_closure: float = 1.0
    """Weight of the force-closure term in this phase."""
    penetration: float = 1000.0
    """Weight of the penetration, scene-in-hand and approach terms in this phase."""
    lr_scale: float = 0.5
    """Step sizes of this phase relative to the main phase's initial ones (decayed linearly as there)."""

    def __post_init__(self) -> None:
        if self.iterations < 0:
            raise ConfigError("FinalPhase", "iterations", self.iterations, "must be an integer >= 0")
        for k in ("distance", "alignment", "force_closure", "penetration", "lr_scale"):
            v = getattr(self, k)
            if not np.isfinite(v) or v < 0:
                raise ConfigError("FinalPhase", k, v, "must be finite and >= 0")


@dataclass(frozen=True)
class RefineConfig:
    """Refining given grasps (:meth:`GraspSynthesizer.refine`): a short descent from each grasp's pose with the
    final phase's weights and the cover's self-penetration term, then the contact phase. It keeps a grasp's
    contacts and moves the fingers off each other: how the stored grasps, validated before the judge's
    ``self_collision`` rule, are brought under it (``cadgrasp data repair``)."""

    iterations: int = 60
    """Adam steps from each grasp's pose."""
    self_cover: float = 1000.0
    """Weight of the cover's self-penetration term (``SynthWeights.self_cover``)."""
    distance: float = 1000.0
    """Weight of the active contacts' distance to the target: they stay on it."""
    alignment: float = 10.0
    penetration: float = 1000.0
    """Weight of the penetration, scene-in-hand and approach terms."""
    lr_scale: float = 0.5
    """Step sizes relative to ``SynthConfig``'s (decayed linearly as there)."""

    def __post_init__(self) -> None:
        if self.iterations < 0:
            raise ConfigError("RefineConfig", "iterations", self.iterations, "must be an integer >= 0")
        for k in ("self_cover", "distance", "alignment", "penetration", "lr_scale"):
            v = getattr(self, k)
            if not np.isfinite(v) or v < 0:
                raise ConfigError("RefineConfig", k, v, "must be finite and >= 0")


@dataclass(frozen=True)
class SynthConfig:
    iterations: int = 200
    lr_translation_m: float = 2e-3
    """Adam step size of the palm translation [m per step]."""
    lr_rotation: float = 1e-2
    """Adam step size of the 6-D rotation (unitless, ~rad per step)."""
    lr_joints: float = 2e-2
    """Adam step size of the joints [rad per step]."""
    lr_final_fraction: float = 0.1
    """Step sizes decay linearly to this fraction at the last iteration."""
    init_oversample: int = 4
    init_gap_m: tuple[float, float] = (0.0, 0.03)
    init_palm_shift_m: float = 0.04
    approach_jitter_deg: float = 20.0
    min_elevation_deg: float = 0.0
    """Approach directions (object -> palm) at least this far above the horizontal [deg]."""
    joint_jitter_rad: float = 0.15
    min_other_fingers: int = 2
    """Each particle uses the thumb and a random subset of at least this many other fingers."""
    surface_points: int = 600
    """Hand surface points away from the fingertips (FPS of the collision-surface samples) for the
    penetration term; the fingertip links keep all their samples."""
    feature_spacing_m: float = 0.012
    """Spacing of the points added along the crease edges of the hand's convex pieces [m]..."""
    tip_feature_spacing_m: float = 0.004
    """... and on the fingertip links, which touch the objects [m]."""
    object_samples: int = 600
    """Surface samples per object for the scene-in-hand term..."""
    object_feature_spacing_m: float = 0.006
    """... plus its vertices and points along its crease edges this far apart [m]."""
    margin_m: float = 0.001
    """Penetration terms count points closer than this to the other surface [m], so that sharp
    geometry cannot slip between samples."""
    torque_scale_m: float = 0.05
    approach_backoff_m: float = 0.10
    """The evaluator's pre-grasp back-off (EvalConfig.pregrasp_backoff_m) [m]."""
    approach_clearance_m: float = 0.003
    """Clearance the approach term asks for at the pre-grasp (the validation filter wants > 2.5 mm) [m]."""
    approach_point_stride: int = 4
    """Every this-many hand point takes part in the approach term (cost)."""
    reach_m: float = 0.2
    """Scene points this far beyond the target's extent take part in the scene-in-hand term [m]."""
    threads: int | None = 1
    """torch intra-op threads while optimizing on the CPU (restored afterwards; None keeps torch's). One
    thread is the default: the ops are small, results are then bitwise reproducible, and ``cadgrasp
    synth`` parallelizes over scenes with worker processes instead."""
    weights: SynthWeights = field(default_factory=SynthWeights)
    final: FinalPhase = field(default_factory=FinalPhase)
    """The optimizer's last phase: contact distance weighted high (``FinalPhase``)."""
    contact: ContactConfig = field(default_factory=ContactConfig)
    """The contact phase after the optimization: each active finger closed along its joints until its
    distal link touches the target (exact MuJoCo distance, ``contact.py``)."""

    def __post_init__(self) -> None:
        if self.threads is not None and self.threads < 1:
            raise ConfigError("SynthConfig", "threads", self.threads, "must be an integer >= 1, or None")
        if self.iterations < 0:
            raise ConfigError("SynthConfig", "iterations", self.iterations, "must be an integer >= 0")
        for k in ("init_oversample", "surface_points"):
            if getattr(self, k) < 1:
                raise ConfigError("SynthConfig", k, getattr(self, k), "must be an integer >= 1")
        if not 0 <= self.init_gap_m[0] <= self.init_gap_m[1]:
            raise ConfigError("SynthConfig", "init_gap_m", self.init_gap_m, "must be an increasing pair of lengths [m]")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class SynthResult:
    grasps: GraspSet
    """B candidates for one target, table frame."""
    terms: dict[str, np.ndarray]
    """Per term (B,) values at the optimized pose (before the contact phase), plus ``contact_gap_max_m``
    (largest |distance| of an active contact: exact, after the contact phase, when it ran) and
    ``penetration_max_m`` (deepest hand surface point)."""
    contact_mask: np.ndarray
    """(B, F) fingers used per particle (thumb first)."""
    seconds: float
    contact_gap_m: np.ndarray | None = None
    """(B, F) exact signed distance of each active finger's distal link to the target after the contact
    phase, nan for inactive fingers (negative = penetration) [m]; None when the phase is off."""


def _random_rotations_about(axis: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Frames (n, 3, 3) with z = axis (n, 3) unit and x uniformly rolled about it."""
    n = len(axis)
    helper = np.where(np.abs(axis[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(axis, e1)
    phi = rng.uniform(0, 2 * np.pi, n)[:, None]
    x = np.cos(phi) * e1 + np.sin(phi) * e2
    y = np.cross(axis, x)
    return np.stack([x, y, axis], -1)


class GraspSynthesizer:
    """Synthesizes grasp candidates of one hand on scene objects (see module docstring)."""

    pair_slack_m: float = 0.02
    """Slack [m] of the penetration terms' reused candidate pairs during a descent (:class:`NearPairs`, for the
    scene penetration, the approach term and the scene points in the hand; 0: a full search every step). Not a
    setting: the energies are the same either way (tested), only faster."""

    def __init__(self, hand: str, config: SynthConfig | None = None, device: str | torch.device = "cpu") -> None:
        self.cfg = cfg = config or SynthConfig()
        self.device = torch.device(device)
        self.spec = get_hand(hand)
        self.hand = HandModel(self.spec, device=self.device, dtype=torch.float32)
        ps = sample_hand_point_sets(self.hand)
        pts, link = hand_collision_points(
            self.hand, ps, cfg.surface_points, cfg.feature_spacing_m, cfg.tip_feature_spacing_m
        )
        self.surf_pts, self.surf_link = pts.to(self.device), link.to(self.device)
        self.kp, self.kp_r, self.kp_link = ps.keypoints, ps.keypoint_radius, ps.keypoint_link
        # the collision surface and the self-penetration keypoints carried by one product per link (the gather of
        # a 4x4 pose per point and its backward were a third of a step: 3,507 LEAP points)
        self._carry = PointCarrier(
            [(self.surf_pts, self.surf_link), (self.kp.to(self.device), self.kp_link.to(self.device))]
        )
        self.kp_pairs = ps.keypoint_pairs(self.hand)
        self.T_palm_root = torch.linalg.inv(self.hand.T_root_palm)
        self.hand_pieces = build_hand_pieces(self.hand)
        self.n_fingers = len(self.spec.fingertips)
        self._contact: ContactModel | None = None
        self._cover: LinkPolytopes | None = None

    @property
    def cover(self) -> LinkPolytopes:
        """The links' cover polytopes of the ``self_cover`` term (built on first use: it parses the visual meshes)."""
        if self._cover is None:
            self._cover = link_polytopes(self.hand)
        return self._cover

    def contact_model(self, scene: Scene) -> ContactModel:
        """The exact-distance model of ``scene`` (compiled once per scene object, then reused)."""
        if self._contact is None or self._contact.scene is not scene:
            self._contact = ContactModel(scene, self.spec.name, self.cfg.contact)
        return self._contact

    # -- initialization -------------------------------------------------------------------------------
    def _init(self, pieces: ScenePieces, obj: int, n: int, rng: np.random.Generator):
        cfg = self.cfg
        S = pieces.surface_points[obj]
        c = 0.5 * (S.min(0) + S.max(0))
        M = n * cfg.init_oversample
        uz = rng.uniform(np.sin(np.radians(cfg.min_elevation_deg)), 1.0, M)
        phi = rng.uniform(0, 2 * np.pi, M)
        u = np.stack([np.sqrt(1 - uz**2) * np.cos(phi), np.sqrt(1 - uz**2) * np.sin(phi), uz], 1)
        extent = ((S - c) @ u.T).max(0)  # (M,)
        # palm normal (z, back of the hand) tilted from u by up to the jitter angle
        tilt = _random_rotations_about(u, rng)
        ang = np.radians(cfg.approach_jitter_deg) * np.sqrt(rng.uniform(0, 1, M))
        z = np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * tilt[:, :, 0]
        R = _random_rotations_about(z / np.linalg.norm(z, axis=1, keepdims=True), rng)
        gap = rng.uniform(*cfg.init_gap_m, M)
        p = c + u * (extent + gap)[:, None] - cfg.init_palm_shift_m * R[:, :, 0]
        lo, hi = self.hand.q_lower.cpu().numpy(), self.hand.q_upper.cpu().numpy()
        q0 = np.asarray(self.spec.default_open_q)
        q = np.clip(q0 + rng.uniform(-1, 1, (M, len(q0))) * cfg.joint_jitter_rad, lo, hi)
        f = lambda a: torch.as_tensor(a, dtype=torch.float32, device=self.device)  # noqa: E731
        t, R, q = f(p), f(R), f(q)
        if M > n:  # collision-aware: keep the n starts with the least scene penetration
            with torch.no_grad():
                depth = penetration_energy(scene_penetration(pieces, self._surface(t, R, q), cfg.margin_m))
            noise = f(rng.uniform(0, 1e-6, M))
            keep = torch.argsort(depth + noise)[:n]
            t, R, q = t[keep], R[keep], q[keep]
        mask = np.zeros((n, self.n_fingers), bool)
        mask[:, 0] = True
        others = self.n_fingers - 1
        for i in range(n):
            k = rng.integers(min(cfg.min_other_fingers, others), others + 1)
            mask[i, 1 + rng.choice(others, size=k, replace=False)] = True
        return t, R, q, torch.as_tensor(mask, device=self.device), f(c)

    def _scene_points(self, pieces: ScenePieces, obj: int) -> StaticPoints:
        """Surface samples and vertices of every object within reach of the target (P, 3) [m]."""
        S = pieces.surface_points[obj]
        c = 0.5 * (S.min(0) + S.max(0))
        reach = np.linalg.norm(S - c, axis=1).max() + self.cfg.reach_m
        pts = np.concatenate([np.concatenate([p, v]) for p, v in zip(pieces.surface_points, pieces.features)])
        return StaticPoints(pts[np.linalg.norm(pts - c, axis=1) < reach], self.device)

    def _root(self, t: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        """T_table_root (B, 4, 4) for palm poses: translation t (B, 3) [m], rotation R (B, 3, 3)."""
        T = torch.zeros(t.shape[0], 4, 4, device=self.device, dtype=t.dtype)
        T[:, :3, :3] = R
        T[:, :3, 3] = t
        T[:, 3, 3] = 1.0
        return T @ self.T_palm_root

    def _poses(self, t: torch.Tensor, R: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return self.hand.forward_kinematics(q, self._root(t, R))

    def _surface(self, t: torch.Tensor, R: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return self._carry(self._poses(t, R, q))[0]

    # -- energies -------------------------------------------------------------------------------------
    def energies(
        self,
        t: torch.Tensor,
        r6: torch.Tensor,
        q: torch.Tensor,
        pieces: ScenePieces,
        obj: int,
        mask: torch.Tensor,
        centre: torch.Tensor,
        scene_points: StaticPoints,
        weights: SynthWeights | None = None,
        near: dict[str, NearPairs] | None = None,
    ) -> dict[str, torch.Tensor]:
        """Every term (B,) and the weighted ``total`` for palm poses (t (B, 3), r6 (B, 6)) and joints
        (``weights``: None = ``SynthConfig.weights``). ``near`` (keys ``surface``, ``approach``, ``in_hand``) carries
        the penetration terms' candidate pairs from one call to the next (the same energies, fewer searches)."""
        w, cfg = weights or self.cfg.weights, self.cfg
        near = near or {}
        poses = self._poses(t, rot6d_to_matrix(r6), q)
        tips, pad_n = self.hand.fingertips(poses)
        sdf, obj_n = object_sdf(pieces, tips, obj)
        surface, keypoints = self._carry(poses)
        depth = scene_penetration(pieces, surface, cfg.margin_m, near=near.get("surface"))
        in_hand = points_in_hand(self.hand_pieces, poses, scene_points, cfg.margin_m, near=near.get("in_hand"))
        e = {
            "force_closure": force_closure_energy(tips, obj_n, centre, mask, cfg.torque_scale_m),
            "distance": contact_distance_energy(sdf, mask),
            "alignment": pad_alignment_energy(pad_n, obj_n, mask),
            "penetration": penetration_energy(depth),
            "scene_in_hand": penetration_energy(in_hand),
            "self_penetration": self_penetration_energy(keypoints, self.kp_r, self.kp_pairs),
            "joint": joint_limit_energy(q, self.hand.q_lower, self.hand.q_upper),
        }
        if w.self_cover > 0:
            e["self_cover"] = self_penetration_energy_exact(poses, self.cover, cfg.margin_m)
        e["total"] = sum(getattr(w, k) * v for k, v in e.items())
        e["contact_gap_max_m"] = (sdf.abs() * mask).max(-1).values.detach()
        if w.approach > 0:  # the same joints, rigidly backed off: a cheap proxy of the evaluator's pre-grasp
            z = poses[:, :1, :3, :3] @ self.hand.T_root_palm[:3, 2]  # (B, 1, 3) palm +z of the root frame
            pre = surface[:, :: cfg.approach_point_stride] + cfg.approach_backoff_m * z
            approach = scene_penetration(pieces, pre, cfg.approach_clearance_m, near=near.get("approach"))
            e["approach"] = penetration_energy(approach)
            e["total"] = e["total"] + w.approach * e["approach"]
        deepest = torch.maximum(depth.max(-1).values, in_hand.max(-1).values)
        e["penetration_max_m"] = (deepest - cfg.margin_m).clamp_min(0).detach()
        return e

    # -- optimization ---------------------------------------------------------------------------------
    def _descend(
        self, params: list[torch.Tensor], args: tuple, iterations: int, lrs: tuple, weights: SynthWeights
    ) -> None:
        """``iterations`` Adam steps on ``params`` [t, r6, q] in place (step sizes ``lrs``, decayed
        linearly to ``lr_final_fraction``), joints projected onto their limits after every step."""
        cfg = self.cfg
        opt = torch.optim.Adam([{"params": [p], "lr": lr} for p, lr in zip(params, lrs)])
        steps = max(iterations, 1)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 1 - (1 - cfg.lr_final_fraction) * i / steps)
        lo, hi = self.hand.q_lower, self.hand.q_upper
        near = None
        if self.pair_slack_m > 0:
            near = {k: NearPairs(self.pair_slack_m) for k in ("surface", "approach", "in_hand")}
        for _ in range(iterations):
            e = self.energies(*params, *args, weights=weights, near=near)["total"]
            opt.zero_grad()
            torch.nan_to_num(e, nan=0.0, posinf=0.0).sum().backward()
            for p in params:  # a NaN gradient must not poison the other particles
                torch.nan_to_num_(p.grad, nan=0.0, posinf=0.0, neginf=0.0)
            opt.step()
            sched.step()
            with torch.no_grad():
                params[2].copy_(torch.maximum(torch.minimum(params[2], hi), lo))

    def synthesize(
        self, scene: Scene, target: int | str, n: int, seed: int = 0, pieces: ScenePieces | None = None
    ) -> SynthResult:
        """n candidate grasps of ``scene.objects[target]`` (index or name)."""
        with torch_threads(self.cfg.threads if self.device.type == "cpu" else None):
            return self._synthesize(scene, target, n, seed, pieces)

    def _synthesize(
        self, scene: Scene, target: int | str, n: int, seed: int, pieces: ScenePieces | None
    ) -> SynthResult:
        t0 = time.perf_counter()
        names = scene.object_names()
        obj = (names.index(target) if target in names else -1) if isinstance(target, str) else int(target)
        if not 0 <= obj < len(names):
            raise InputError(f"target {target!r} is not an object of scene {scene.name!r}; use one of {names}")
        if n < 1:
            raise ConfigError("synthesize", "n", n, "n must be >= 1 grasps")
        cfg = self.cfg
        pieces = pieces or build_scene_pieces(scene, cfg.object_samples, 0, self.device, cfg.object_feature_spacing_m)
        rng = np.random.default_rng(seed)
        t, R, q, mask, centre = self._init(pieces, obj, n, rng)
        scene_points = self._scene_points(pieces, obj)
        params = [t.clone().requires_grad_(True), matrix_to_rot6d(R).requires_grad_(True), q.requires_grad_(True)]
        args = (pieces, obj, mask, centre, scene_points)
        lrs = (cfg.lr_translation_m, cfg.lr_rotation, cfg.lr_joints)
        self._descend(params, args, cfg.iterations, lrs, cfg.weights)
        fp = cfg.final
        if fp.iterations > 0:
            pen = dict(penetration=fp.penetration, scene_in_hand=fp.penetration, approach=fp.penetration)
            w = replace(
                cfg.weights, distance=fp.distance, alignment=fp.alignment, force_closure=fp.force_closure, **pen
            )
            params = [p.detach().clone().requires_grad_(True) for p in params]
            self._descend(params, args, fp.iterations, tuple(fp.lr_scale * lr for lr in lrs), w)
        with torch.no_grad():
            e = self.energies(*params, pieces, obj, mask, centre, scene_points)
        tp, r6, qq = (p.detach() for p in params)
        T = self._root(tp, rot6d_to_matrix(r6)).cpu().double().numpy()
        U, _, Vt = np.linalg.svd(T[:, :3, :3])  # re-orthonormalize float32 rounding
        T[:, :3, :3] = U @ Vt
        total = torch.nan_to_num(e["total"], nan=1e10, posinf=1e10).cpu().numpy()
        grasps = GraspSet(self.spec.name, self.spec.joint_names, T, qq.cpu().double().numpy(), -total, [names[obj]] * n)
        terms = {k: torch.nan_to_num(v, nan=1e10).detach().cpu().double().numpy() for k, v in e.items()}
        mask_np, gaps = mask.cpu().numpy(), None
        if cfg.contact.enabled and cfg.contact.select:
            grasps.q, gaps, mask_np = self.contact_model(scene).close_and_select(grasps, mask_np)
            terms["contact_gap_max_m"] = np.nanmax(np.abs(gaps), axis=1)
        elif cfg.contact.enabled:
            cm = self.contact_model(scene)
            grasps.q, gaps = cm.close(grasps, mask_np)
            mask_np = cm.without_blocked(gaps, mask_np)
            gaps = np.where(mask_np, gaps, np.nan)
            terms["contact_gap_max_m"] = np.nanmax(np.abs(gaps), axis=1)
        return SynthResult(grasps, terms, mask_np, time.perf_counter() - t0, gaps)

    def refine(
        self,
        scene: Scene,
        grasps: GraspSet,
        fingers: np.ndarray,
        config: RefineConfig | None = None,
        pieces: ScenePieces | None = None,
    ) -> tuple[GraspSet, np.ndarray, np.ndarray]:
        """``grasps`` (N, of this hand, table frame) refined (:class:`RefineConfig`), with their active fingers
        ``fingers`` (N, F) bool closed onto their targets; returns the refined copy (same order, extras kept), the
        active fingers' exact gaps (N, F) [m] (nan for inactive ones) and the active fingers (N, F) bool (fewer
        where the contact phase dropped a blocked one, ``ContactConfig.drop_blocked``)."""
        with torch_threads(self.cfg.threads if self.device.type == "cpu" else None):
            return self._refine(scene, grasps, np.asarray(fingers, bool), config or RefineConfig(), pieces)

    def _refine(
        self, scene: Scene, grasps: GraspSet, fingers: np.ndarray, rc: RefineConfig, pieces: ScenePieces | None
    ) -> tuple[GraspSet, np.ndarray, np.ndarray]:
        cfg, names = self.cfg, scene.object_names()
        if grasps.hand != self.spec.name:
            raise InputError(f"grasps of hand {grasps.hand!r} cannot be refined by a {self.spec.name!r} synthesizer")
        unknown = sorted(set(grasps.target) - set(names))
        if unknown:
            raise InputError(f"grasp targets {unknown} are not objects of scene {scene.name!r}")
        pieces = pieces or build_scene_pieces(scene, cfg.object_samples, 0, self.device, cfg.object_feature_spacing_m)
        out = grasps.subset(np.arange(len(grasps)))
        w = replace(
            cfg.weights,
            distance=rc.distance,
            alignment=rc.alignment,
            penetration=rc.penetration,
            scene_in_hand=rc.penetration,
            approach=rc.penetration,
            self_cover=rc.self_cover,
        )
        lrs = tuple(rc.lr_scale * lr for lr in (cfg.lr_translation_m, cfg.lr_rotation, cfg.lr_joints))
        f = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=self.device)  # noqa: E731
        T_root_palm = self.hand.T_root_palm.detach().cpu().double().numpy()
        for obj, name in enumerate(names):
            idx = np.flatnonzero(np.asarray(grasps.target) == name)
            if len(idx) == 0 or rc.iterations == 0:
                continue
            S = pieces.surface_points[obj]
            centre = f(0.5 * (S.min(0) + S.max(0)))
            T_palm = grasps.T_table_wrist[idx] @ T_root_palm
            q = np.clip(grasps.q[idx], self.hand.q_lower.cpu().numpy(), self.hand.q_upper.cpu().numpy())
            params = [
                f(T_palm[:, :3, 3]).requires_grad_(True),
                matrix_to_rot6d(f(T_palm[:, :3, :3])).requires_grad_(True),
                f(q).requires_grad_(True),
            ]
            args = (
                pieces,
                obj,
                torch.as_tensor(fingers[idx], device=self.device),
                centre,
                self._scene_points(pieces, obj),
            )
            self._descend(params, args, rc.iterations, lrs, w)
            tp, r6, qq = (p.detach() for p in params)
            T = self._root(tp, rot6d_to_matrix(r6)).cpu().double().numpy()
            U, _, Vt = np.linalg.svd(T[:, :3, :3])
            T[:, :3, :3] = U @ Vt
            out.T_table_wrist[idx], out.q[idx] = T, qq.cpu().double().numpy()
        gaps, active = np.full(fingers.shape, np.nan), fingers.copy()
        if cfg.contact.enabled:
            cm = self.contact_model(scene)
            out.q, gaps = cm.close(out, fingers)
            active = cm.without_blocked(gaps, fingers)
            gaps = np.where(active, gaps, np.nan)
        return out, gaps, active
