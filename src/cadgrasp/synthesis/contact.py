"""Exact fingertip-object gaps, and closing the active fingers until they touch.

The synthesizer's energies measure contact on sampled, conservative geometry (``scene_sdf.py``), and the
candidates it returns leave the active fingertips a median 12.8 mm from the object (``data/train_small``, the
first synthesized data): the evaluator's squeeze closes that gap, so the stored pose does not touch and its IBS
often has no contacts. This module measures the gap exactly and closes it:

* :class:`ContactModel` is the evaluation world of one scene and hand (``sim_eval.world``: the same
  geoms the evaluator collides) used statically: the hand is placed at a pose, kinematics computed, and
  ``mujoco.mj_geomDistance`` gives the signed distance [m] (negative = penetration) between every
  collision geom of a finger's distal link and every geom of the target object;
* :meth:`ContactModel.gaps` reports that distance per grasp and active finger;
* :meth:`ContactModel.close` moves each active finger along its own joints only (wrist and other fingers
  fixed) until its distal link sits ``target_gap_m`` from the target: Gauss-Newton on the exact distance
  with a finite-difference gradient over the finger's joints, damped, each step capped and clamped to the
  joint limits. A finger that cannot reach keeps its best pose; validation rejects the grasp.

Why a per-finger line search rather than a final optimizer phase with a high distance weight: measured
in docs/synthesis.md (the optimizer's distance is on sampled, inflated geometry and trades off against
the penetration terms, so it stalls millimetres away; the exact search does not).
"""

from dataclasses import asdict, dataclass, field

import mujoco
import numpy as np

from cadgrasp.configs import LEGACY
from cadgrasp.errors import ConfigError
from cadgrasp.geometry.rotations import matrix_to_quat
from cadgrasp.kinematics.registry import get_hand
from cadgrasp.sim_eval import EvalConfig
from cadgrasp.sim_eval.pose_check import deepest_pair
from cadgrasp.sim_eval.world import HAND_PREFIX, build_world
from cadgrasp.structures import GraspSet, Scene


@dataclass(frozen=True)
class ContactConfig:
    enabled: bool = True
    """Close the active fingers onto the target after the optimization (False: store the optimizer's
    joints as they are, the first synthesized data's behaviour)."""
    target_gap_m: float = 0.0005
    """Distance the search aims at between a finger's distal link and the target [m]: just off the
    surface, so float noise cannot push it past the penetration filter."""
    tolerance_m: float = 0.0005
    """A finger is done when its distance is within this of the target gap [m]."""
    iterations: int = 12
    """Gauss-Newton steps per grasp at most (each: every unfinished active finger once)."""
    max_step_rad: float = 0.25
    """Largest change of one joint per step [rad]: the distance is only locally linear in the joints."""
    damping: float = 1e-4
    """Added to |grad d|^2 [m^2 / rad^2] in the step -err grad / (|grad|^2 + damping), so a finger whose
    distance barely depends on its joints (out of reach) takes small steps instead of huge ones."""
    fd_step_rad: float = 1e-4
    """Finite-difference step of the distance gradient [rad]."""
    chain_penetration_max_m: float = 0.001
    """A step is refused when it pushes any link of the finger deeper than this into an object or the
    table [m] (or deeper than it already was): a finger whose middle phalanx would have to enter the
    target, or a neighbour, to touch stays open, and validation rejects the grasp."""
    self_penetration_max_m: float | None = field(default=0.0005, metadata={LEGACY: None})
    """A step is also refused when it pushes any link of the finger deeper than this into another finger or the
    palm [m] (or deeper than it already was), on the geometry that covers the real links (the judge's
    ``self_collision`` rule, 1 mm). None: not checked (the search before that rule, which closed fingers
    through each other)."""
    drop_blocked: bool = field(default=True, metadata={LEGACY: False})
    """After closing, an active finger that did not reach the target (stopped by the guard above: a middle finger
    between index and ring that would cross one of them) leaves the active set when the thumb and
    ``min_other_fingers`` others touch (within ``select_gap_m``); else the set stays, and validation rejects the
    grasp by its gap. False: the set stays as the optimizer chose it."""
    select: bool = False
    """Choose the active fingers after closing: every finger (active or not) is closed onto the target,
    and the active set becomes the fingers that touch (within ``select_gap_m``), when that set holds
    the thumb and at least ``min_other_fingers`` others (else the optimizer's set stays, and validation
    rejects the grasp). A finger that did not reach and was not active keeps its optimized joints."""
    select_gap_m: float = 0.0015
    """A finger touches when its distal link is at most this far from the target [m] (and no deeper
    inside it): below the validation's 2 mm, so a selected finger passes it."""
    min_other_fingers: int = 2
    """Fingers besides the thumb a selected set needs (a stored grasp: thumb + at least two others)."""
    distmax_m: float = 0.2
    """Distances are exact up to this [m] (mj_geomDistance's cap); farther fingers report it."""

    def __post_init__(self) -> None:
        for k in ("tolerance_m", "max_step_rad", "chain_penetration_max_m", "damping", "fd_step_rad", "distmax_m"):
            if not np.isfinite(getattr(self, k)) or getattr(self, k) <= 0:
                raise ConfigError("ContactConfig", k, getattr(self, k), "must be finite and > 0")
        if self.iterations < 0:
            raise ConfigError("ContactConfig", "iterations", self.iterations, "must be an integer >= 0")
        if not self.target_gap_m < self.select_gap_m <= 0.002:
            raise ConfigError("ContactConfig", "select_gap_m", self.select_gap_m, "must be in (target_gap_m, 0.002] m")
        if self.min_other_fingers < 1:
            raise ConfigError("ContactConfig", "min_other_fingers", self.min_other_fingers, "must be an integer >= 1")
        if not 0 <= self.target_gap_m < 0.002:
            raise ConfigError(
                "ContactConfig", "target_gap_m", self.target_gap_m, "must be in [0, 0.002) m (the validation gap)"
            )

    def to_dict(self) -> dict:
        return asdict(self)


def fingers_to_bits(fingers: np.ndarray) -> np.ndarray:
    """(N,) int bit masks of the grasp files' ``fingers`` column (thumb = bit 0) from (N, F) bool active fingers."""
    fingers = np.asarray(fingers, dtype=bool)
    return (fingers * (1 << np.arange(fingers.shape[1]))).sum(1)


def fingers_from_bits(bits: np.ndarray, n_fingers: int) -> np.ndarray:
    """(N, F) bool active fingers from the grasp files' ``fingers`` bit masks (N,) (thumb = bit 0)."""
    return (np.asarray(bits, dtype=np.int64)[:, None] >> np.arange(n_fingers)) & 1 == 1


class ContactModel:
    """Exact distances between the fingers' distal links and the objects of one scene (see module doc)."""

    def __init__(self, scene: Scene, hand: str, config: ContactConfig | None = None) -> None:
        self.cfg = config or ContactConfig()
        self.scene = scene
        self.spec = spec = get_hand(hand)
        self.world = w = build_world(scene, spec, EvalConfig())
        m = self.model = w.model
        self.data = mujoco.MjData(m)
        self.tip_geoms = [np.flatnonzero(m.geom_bodyid == m.body(HAND_PREFIX + t.body).id) for t in spec.fingertips]
        index = {n: i for i, n in enumerate(spec.joint_names)}
        # per finger, the spec indices of the joints on its chain (hinges of the chain's bodies)
        self.finger_joints: list[np.ndarray] = []
        for chain in spec.finger_chains:
            js = []
            for link in chain:
                b = m.body(HAND_PREFIX + link).id
                for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
                    name = m.joint(j).name.removeprefix(HAND_PREFIX)
                    if name in index:
                        js.append(index[name])
            self.finger_joints.append(np.array(js, dtype=int))
        # per finger, every geom of its chain (for the no-penetration guard of the search)
        self.chain_geoms = [
            np.flatnonzero(np.isin(m.geom_bodyid, [m.body(HAND_PREFIX + b).id for b in chain]))
            for chain in spec.finger_chains
        ]
        # per finger, the judge's self-collision pairs (cover geoms) that involve its chain
        self.finger_self_pairs = [w.self_pairs[np.isin(w.self_pairs, g).any(1)] for g in self.chain_geoms]
        self.scene_geoms = np.concatenate([*w.object_geoms, [w.table_geom]]).astype(int)
        lo, hi = m.jnt_range[[m.joint(HAND_PREFIX + n).id for n in spec.joint_names]].T
        self.q_lower, self.q_upper = lo.copy(), hi.copy()

    @property
    def n_fingers(self) -> int:
        return len(self.tip_geoms)

    def _target_geoms(self, target: str) -> np.ndarray:
        return self.world.object_geoms[self.world.object_names.index(target)]

    def _place(self, T_table_wrist: np.ndarray, q: np.ndarray) -> None:
        w, d = self.world, self.data
        a = w.hand_root_qpos_adr
        d.qpos[a : a + 3] = T_table_wrist[:3, 3]
        d.qpos[a + 3 : a + 7] = matrix_to_quat(T_table_wrist[:3, :3])
        d.qpos[w.hand_joint_qpos_adr] = q
        mujoco.mj_kinematics(self.model, d)

    def _finger_distance(self, f: int, target_geoms: np.ndarray) -> float:
        """Signed distance [m] of finger f's distal geoms to the target at the placed configuration."""
        m, d, best = self.model, self.data, self.cfg.distmax_m
        for g in self.tip_geoms[f]:
            for h in target_geoms:
                best = min(best, mujoco.mj_geomDistance(m, d, int(g), int(h), best, None))
        return float(best)

    def _chain_clearance(self, f: int) -> float:
        """Smallest signed distance [m] of finger f's chain geoms to any object or the table (placed
        configuration), capped at 1 cm; a bounding-sphere test skips pairs surely farther."""
        m, d, best = self.model, self.data, 0.01
        a, b = self.chain_geoms[f], self.scene_geoms
        gap = np.linalg.norm(d.geom_xpos[a][:, None] - d.geom_xpos[b][None], axis=-1)
        gap -= m.geom_rbound[a][:, None] + m.geom_rbound[b][None]
        gap[:, m.geom_rbound[b] == 0] = -1  # the table plane has no bounding sphere
        for i, j in zip(*np.nonzero(gap < best)):
            best = min(best, mujoco.mj_geomDistance(m, d, int(a[i]), int(b[j]), best, None))
        return float(best)

    def _self_clearance(self, f: int) -> float:
        """Smallest signed distance [m] of finger f's links to other fingers' links and the palm (placed
        configuration; the judge's self-collision pairs), capped at 1 cm."""
        return deepest_pair(self.model, self.data, self.finger_self_pairs[f], 0.01)[0]

    def finger_gaps(self, T_table_wrist: np.ndarray, q: np.ndarray, target: str) -> np.ndarray:
        """(F,) signed distance [m] of every finger's distal link to ``target`` (negative = penetration),
        hand at this wrist pose with joints ``q`` (J,) clamped to their limits; capped at ``distmax_m``."""
        self._place(np.asarray(T_table_wrist, float), np.clip(q, self.q_lower, self.q_upper))
        tg = self._target_geoms(target)
        return np.array([self._finger_distance(f, tg) for f in range(self.n_fingers)])

    def gaps(self, grasps: GraspSet, fingers: np.ndarray | None = None) -> np.ndarray:
        """(N, F) signed distance [m] from each active finger's distal collision geoms to the grasp's target
        (negative = penetration), nan for inactive fingers. ``fingers`` (N, F) bool; None: the grasps'
        ``extras['fingers']`` bit masks, or every finger when the grasps have none."""
        active = self.active(grasps, fingers)
        out = np.full(active.shape, np.nan)
        for i in range(len(grasps)):
            g = self.finger_gaps(grasps.T_table_wrist[i], grasps.q[i], grasps.target[i])
            out[i, active[i]] = g[active[i]]
        return out

    def active(self, grasps: GraspSet, fingers: np.ndarray | None) -> np.ndarray:
        """(N, F) bool active fingers (see :meth:`gaps`)."""
        n, F = len(grasps), self.n_fingers
        if fingers is None:
            bits = (grasps.extras or {}).get("fingers")
            return fingers_from_bits(bits, F) if bits is not None else np.ones((n, F), bool)
        fingers = np.asarray(fingers, dtype=bool)
        if fingers.shape != (n, F):
            raise ConfigError("ContactModel", "fingers", fingers.shape, f"must be (N, F) = ({n}, {F}) bool")
        return fingers

    def close(self, grasps: GraspSet, fingers: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Joints (N, J) with every active finger closed (or opened) onto the target, and their gaps (N, F)
        as :meth:`gaps` reports them. The wrist poses and the inactive fingers do not move."""
        active = self.active(grasps, fingers)
        q_out = np.clip(np.array(grasps.q, dtype=float), self.q_lower, self.q_upper)
        gaps = np.full(active.shape, np.nan)
        for i in range(len(grasps)):
            q_out[i], g = self._close_guarded(grasps.T_table_wrist[i], q_out[i], grasps.target[i], active[i])
            gaps[i, active[i]] = g[active[i]]
        return q_out, gaps

    def without_blocked(self, gaps: np.ndarray, active: np.ndarray) -> np.ndarray:
        """(N, F) bool: the active fingers ``active`` that touch (``gaps`` (N, F) [m] within ``select_gap_m``, no
        deeper than ``chain_penetration_max_m``) where the thumb and ``min_other_fingers`` others do
        (``drop_blocked``), else ``active`` as it is."""
        cfg, out = self.cfg, np.array(active, dtype=bool)
        if not cfg.drop_blocked:
            return out
        with np.errstate(invalid="ignore"):
            touch = out & (gaps <= cfg.select_gap_m) & (gaps >= -cfg.chain_penetration_max_m)
        ok = touch[:, 0] & (touch[:, 1:].sum(1) >= cfg.min_other_fingers)
        out[ok] = touch[ok]
        return out

    def _close_guarded(self, T: np.ndarray, q: np.ndarray, target: str, active: np.ndarray):
        """:meth:`_close_one` free of the self-penetration guard first; when that leaves fingers in each other
        deeper than ``self_penetration_max_m``, again with the guard. The guard alone stops fingers that brush a
        neighbour's cover on their way to the target (measured: more grasps then fail by their contact gap)."""
        q_free, g_free = self._close_one(T, q, target, active, guard_self=False)
        limit = self.cfg.self_penetration_max_m
        if limit is None or self.self_penetration(T, q_free) <= limit:
            return q_free, g_free
        return self._close_one(T, q, target, active, guard_self=True)

    def self_penetration(self, T_table_wrist: np.ndarray, q: np.ndarray) -> float:
        """Deepest penetration [m] between links of different fingers, or a finger and the palm (the judge's
        self-collision pairs on the cover geometry), hand at this pose with joints ``q`` clamped."""
        self._place(np.asarray(T_table_wrist, float), np.clip(q, self.q_lower, self.q_upper))
        return max(0.0, -deepest_pair(self.model, self.data, self.world.self_pairs, 0.01)[0])

    def close_and_select(self, grasps: GraspSet, fingers: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joints (N, J), gaps (N, F) and active fingers (N, F) bool after closing every finger onto the
        target and choosing the touching ones (``ContactConfig.select``; thumb = finger 0). Gaps are
        reported for the returned active fingers, nan elsewhere."""
        cfg, active = self.cfg, self.active(grasps, fingers)
        q0 = np.clip(np.array(grasps.q, dtype=float), self.q_lower, self.q_upper)
        q_out, gaps = q0.copy(), np.full(active.shape, np.nan)
        out = active.copy()
        every = np.ones(self.n_fingers, bool)
        for i in range(len(grasps)):
            q, g = self._close_one(grasps.T_table_wrist[i], q0[i], grasps.target[i], every)
            touch = (g <= cfg.select_gap_m) & (g >= -cfg.chain_penetration_max_m)
            if touch[0] and touch[1:].sum() >= cfg.min_other_fingers:
                out[i] = touch
            for f in np.flatnonzero(~out[i] & ~touch):  # not used and not touching: as optimized
                q[self.finger_joints[f]] = q0[i, self.finger_joints[f]]
            q_out[i] = q
            gaps[i, out[i]] = self.finger_gaps(grasps.T_table_wrist[i], q, grasps.target[i])[out[i]]
        return q_out, gaps, out

    def _close_one(self, T: np.ndarray, q: np.ndarray, target: str, active: np.ndarray, guard_self: bool = False):
        cfg, tg = self.cfg, self._target_geoms(target)
        T = np.asarray(T, float)
        q = q.copy()

        def dist(f: int, qq: np.ndarray) -> float:
            self._place(T, qq)
            return self._finger_distance(f, tg)

        for f in map(int, np.flatnonzero(active)):
            js = self.finger_joints[f]
            for _ in range(cfg.iterations):
                d0 = dist(f, q)
                err = d0 - cfg.target_gap_m
                if abs(err) <= cfg.tolerance_m:
                    break
                grad = np.zeros(len(js))
                for k, j in enumerate(js):
                    qq = q.copy()
                    qq[j] += cfg.fd_step_rad if qq[j] + cfg.fd_step_rad <= self.q_upper[j] else -cfg.fd_step_rad
                    grad[k] = (dist(f, qq) - d0) / (qq[j] - q[j])
                step = np.clip(-err * grad / (grad @ grad + cfg.damping), -cfg.max_step_rad, cfg.max_step_rad)
                q_new = q.copy()
                q_new[js] = np.clip(q[js] + step, self.q_lower[js], self.q_upper[js])
                # backtrack: a step is halved until it brings the distal link closer to the target gap
                # without pushing the finger's chain deeper into the scene than allowed (or than it was)
                self._place(T, q)
                floor = min(-cfg.chain_penetration_max_m, self._chain_clearance(f))
                guard_self = guard_self and cfg.self_penetration_max_m is not None
                self_floor = min(-cfg.self_penetration_max_m, self._self_clearance(f)) if guard_self else 0.0
                for _ in range(4):
                    if (
                        abs(dist(f, q_new) - cfg.target_gap_m) < abs(err)
                        and self._chain_clearance(f) >= floor
                        and (not guard_self or self._self_clearance(f) >= self_floor)
                    ):
                        break
                    q_new[js] = 0.5 * (q_new[js] + q[js])
                else:
                    break
                q = q_new
        self._place(T, q)
        return q, np.array([self._finger_distance(f, tg) for f in range(self.n_fingers)])
