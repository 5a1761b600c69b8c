"""Run grasps through the lift protocol in MuJoCo. The only place that decides success.

Per grasp: the commanded grasp pose is measured (penetration into the scene, self-penetration,
``sim_eval.pose_check``; strict mode fails it beyond its limits), the pre-grasp must be collision-free
(analytic check), then the hand is driven
pre-grasp -> cover -> grasp -> squeeze -> lift -> hold at ``control_hz``. An object is *lifted*
when it ends the lift ``success_height_m`` above its start, *held* when at the end of the hold
it is still up, at rest in the hand and touches >= 2 hand parts (``sim_eval.hold``).
Protocol success (as published): any object lifted. Strict success: the target lifted and held.
Trials are independent (fresh MjData state each), so results do not depend on threading.
"""

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field

import mujoco
import numpy as np
import torch

from cadgrasp.errors import CadGraspError
from cadgrasp.geometry.rotations import matrix_to_quat
from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.kinematics.registry import get_hand
from cadgrasp.sim_eval.collision import hand_scene_clearance
from cadgrasp.sim_eval.config import EvalConfig
from cadgrasp.sim_eval.hold import HoldCheck, check_hold, object_in_hand
from cadgrasp.sim_eval.pose_check import PoseCheck, deepest_pair, table_distance
from cadgrasp.sim_eval.waypoints import Waypoints, compute_waypoints
from cadgrasp.sim_eval.world import HAND_PREFIX, EvalWorld, build_world
from cadgrasp.sim_eval.wrist import WristCarriage
from cadgrasp.structures import GraspSet, Scene

REASONS = (
    "grasp_penetration",
    "self_collision",
    "pregrasp_collision",
    "unstable",
    "not_lifted",
    "dropped",
    "wrong_object",
    "slipped",
    "not_held",
)
"""Failure reasons, first that applies: strict only: ``grasp_penetration`` (the hand at the commanded grasp pose
penetrates an object or the table by more than ``EvalConfig.grasp_penetration_max_m``) and ``self_collision``
(links of different fingers, or a finger and the palm, penetrate each other by more than
``EvalConfig.self_penetration_max_m``); ``pregrasp_collision``; ``unstable`` (the simulation diverged);
``not_lifted`` (the judged object never rose 1 cm); ``dropped`` (it rose >= 1 cm in the lift but ended
it below ``success_height_m``); ``wrong_object`` (strict: another object was lifted, the target not);
``slipped`` (strict: the target was lifted but fell or slid out of the hand during the hold);
``not_held`` (strict: lifted and still up, but touching < ``held_min_parts`` hand parts or moving
relative to the hand). Protocol failures are only ``pregrasp_collision`` to ``dropped``."""
_INSTABILITY_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
)  # MuJoCo resets the state when it hits these, so final heights would be meaningless
_DROP_RISE_M = 0.01  # rose at least this much during the lift before falling back: "dropped"


@dataclass
class GraspRecord:
    index: int
    success: bool
    reason: str | None
    """None on success, else one of REASONS."""
    mode: str
    target: str | None
    pregrasp_clearance_m: float
    """Smallest hand-scene distance at the pre-grasp, capped at 0.01 m."""
    grasp_penetration_m: float = 0.0
    """Deepest hand-scene penetration at the commanded grasp pose [m] (0 when apart; ``sim_eval.pose_check``)."""
    grasp_penetration_with: str | None = None
    """What the hand penetrates most there (an object's name or ``"table"``), None when nothing."""
    self_penetration_m: float = 0.0
    """Deepest penetration between links of different fingers, or a finger and the palm, at the grasp pose [m]."""
    self_penetration_links: list[str] = field(default_factory=list)
    """The two hand bodies of that penetration (empty when none)."""
    lift_height_m: dict[str, float] = field(default_factory=dict)
    """Final z minus initial z of every object [m]."""
    target_inferred: bool = False
    """The grasp file gave no target; ``target`` is the object nearest the palm centre."""
    lifted_objects: list[str] = field(default_factory=list)
    """Objects that ended the lift more than ``success_height_m`` above their start."""
    target_lifted: bool = False
    held_objects: list[str] = field(default_factory=list)
    """Lifted objects that are held at the end of the hold (``sim_eval.hold``)."""
    held: bool = False
    """The target is held; with an inferred target in protocol mode, any lifted object is held."""
    hold_parts: dict[str, list[str]] = field(default_factory=dict)
    """Per lifted object, the hand parts (palm / thumb / fingers) touching it at the end of the hold."""
    hold_speed_m_s: dict[str, float] = field(default_factory=dict)
    """Per lifted object, its speed relative to the hand at the end of the hold [m/s]."""
    hold_slip_m: dict[str, float] = field(default_factory=dict)
    """Per lifted object, how far it moved in the hand root frame during the hold [m]."""
    contacts_after_squeeze: int = 0
    """Hand-object contacts at the end of the squeeze."""
    contacts_after_lift: int = 0
    open_along_m: list[float] = field(default_factory=list)
    """Per fingertip (thumb first), how far the pre-grasp opening solve moved it along the requested
    (outward) direction [m]; the request is ``pregrasp_open_m``."""
    open_ok: bool = True
    """Every fingertip's opening is within ``fingertip_ratio_min/max`` of the request."""
    squeeze_along_m: list[float] = field(default_factory=list)
    """Per fingertip, how far the squeeze solve moved its target along the requested (inward,
    parallel to the palm) direction [m]; the request is ``squeeze_m``. Negative: the wrong way."""
    squeeze_error_m: list[float] = field(default_factory=list)
    """Per fingertip, distance between the solved and the requested squeeze target [m]."""
    squeeze_ok: bool = True
    """Every fingertip's squeeze is within ``fingertip_ratio_min/max`` of the request (reported only:
    the verdict does not use it)."""


@dataclass
class EvalResult:
    mode: str
    hand: str
    scene: str
    records: list[GraspRecord]
    config: dict

    @property
    def n(self) -> int:
        return len(self.records)

    @property
    def success_rate(self) -> float:
        return float(np.mean([r.success for r in self.records])) if self.records else 0.0

    def to_dict(self) -> dict:
        return {
            "mode": self.mode,
            "hand": self.hand,
            "scene": self.scene,
            "n": self.n,
            "success_rate": self.success_rate,
            "records": [asdict(r) for r in self.records],
            "config": self.config,
        }


def _set_root(world: EvalWorld, d: mujoco.MjData, T: np.ndarray) -> None:
    a = world.hand_root_qpos_adr
    d.qpos[a : a + 3] = T[:3, 3]
    d.qpos[a + 3 : a + 7] = matrix_to_quat(T[:3, :3])


def _count_hand_object_contacts(world: EvalWorld, d: mujoco.MjData) -> int:
    if d.ncon == 0:
        return 0
    g = d.contact.geom[: d.ncon]
    hand = np.isin(g, world.hand_geoms)
    obj = np.isin(g, np.concatenate(world.object_geoms)) if world.object_geoms else np.zeros_like(hand)
    return int(np.sum((hand[:, 0] & obj[:, 1]) | (hand[:, 1] & obj[:, 0])))


class Evaluator:
    """Evaluates grasps of one hand in one scene. Reuse it for many grasps."""

    def __init__(self, scene: Scene, hand: str, config: EvalConfig | None = None) -> None:
        self.config = config or EvalConfig()
        self.spec = get_hand(hand)
        self.scene = scene
        self.world = build_world(scene, self.spec, self.config)
        self.hand_model = HandModel(self.spec, dtype=torch.float64)
        self._local = threading.local()
        d = mujoco.MjData(self.world.model)
        mujoco.mj_kinematics(self.world.model, d)
        self.object_z0 = np.array([d.xpos[b, 2] for b in self.world.object_body])

    def _data(self) -> mujoco.MjData:
        d = getattr(self._local, "data", None)
        if d is None:
            d = self._local.data = mujoco.MjData(self.world.model)
        return d

    def _target_of(self, grasps: GraspSet, i: int, wp: Waypoints) -> str | None:
        if grasps.target is not None and grasps.target[i] is not None:
            if grasps.target[i] not in self.world.object_names:
                raise CadGraspError(
                    f"grasp {i}: target {grasps.target[i]!r} is not an object of scene {self.scene.name!r}; "
                    f"objects: {self.world.object_names}"
                )
            return grasps.target[i]
        if not self.world.object_names:
            return None
        # No target given: the object nearest to the palm centre at the grasp pose.
        palm = (wp.T_grasp[i] @ self.spec.T_root_palm_np)[:3, 3]
        d = self._data()
        mujoco.mj_resetData(self.world.model, d)
        mujoco.mj_kinematics(self.world.model, d)
        dist = [np.linalg.norm(d.xpos[b] - palm) for b in self.world.object_body]
        return self.world.object_names[int(np.argmin(dist))]

    def evaluate(self, grasps: GraspSet) -> EvalResult:
        if grasps.hand != self.spec.name:
            raise CadGraspError(f"grasps are for hand {grasps.hand!r}, evaluator is for {self.spec.name!r}")
        if not len(grasps):  # a pipeline may return no grasp (every IBS failed the ranking)
            return EvalResult(self.config.mode, self.spec.name, self.scene.name, [], self.config.to_dict())
        wp = compute_waypoints(self.hand_model, grasps.T_table_wrist, grasps.q, self.config)
        targets = [self._target_of(grasps, i, wp) for i in range(len(grasps))]
        given = [grasps.target is not None and grasps.target[i] is not None for i in range(len(grasps))]
        workers = self.config.n_workers or os.cpu_count() or 1
        if workers == 1 or len(grasps) <= 1:
            records = [self._trial(wp, i, targets[i], given[i]) for i in range(len(grasps))]
        else:
            with ThreadPoolExecutor(max_workers=workers) as ex:
                records = list(ex.map(lambda i: self._trial(wp, i, targets[i], given[i]), range(len(grasps))))
        return EvalResult(self.config.mode, self.spec.name, self.scene.name, records, self.config.to_dict())

    def clearance(self, T_table_wrist: np.ndarray, q: np.ndarray, distmax: float = 0.01) -> float:
        """Smallest hand-scene signed distance [m] (negative = penetration) with the hand at this pose,
        joints clamped to their limits, objects at their scene poses; capped at ``distmax``."""
        d = self._data()
        lo, hi = self.hand_model.q_lower.numpy(), self.hand_model.q_upper.numpy()
        self._reset(d, np.asarray(T_table_wrist), np.clip(q, lo, hi))
        mujoco.mj_kinematics(self.world.model, d)
        return hand_scene_clearance(self.world, d, distmax)

    def check_pose(self, T_table_wrist: np.ndarray, q: np.ndarray) -> PoseCheck:
        """The grasp-pose check (``sim_eval.pose_check``) of the hand at this wrist pose (4, 4) with joints q (J,)
        [rad], clamped to their limits, objects at their scene poses."""
        w, m = self.world, self.world.model
        d = self._data()
        lo, hi = self.hand_model.q_lower.numpy(), self.hand_model.q_upper.numpy()
        self._reset(d, np.asarray(T_table_wrist, float), np.clip(q, lo, hi))
        mujoco.mj_kinematics(m, d)
        d_obj, k = deepest_pair(m, d, w.object_pairs)
        d_tab, _ = table_distance(m, d, w.check_geoms, w.table_geom)
        pen, what = 0.0, None
        if min(d_obj, d_tab) < 0:
            if d_tab < d_obj:
                pen, what = -d_tab, "table"
            else:
                body = m.geom_bodyid[w.object_pairs[k, 1]]
                pen, what = -d_obj, w.object_names[int(np.flatnonzero(w.object_body == body)[0])]
        d_self, k = deepest_pair(m, d, w.self_pairs)
        links = None
        if d_self < 0:
            a, b = w.self_pairs[k]
            links = tuple(m.body(m.geom_bodyid[g]).name[len(HAND_PREFIX) :] for g in (a, b))
        return PoseCheck(float(pen), what, float(max(0.0, -d_self)), links)

    def _reset(self, d: mujoco.MjData, T: np.ndarray, q: np.ndarray) -> None:
        w, m = self.world, self.world.model
        mujoco.mj_resetData(m, d)
        _set_root(w, d, T)
        d.qpos[w.hand_joint_qpos_adr] = q
        d.mocap_pos[w.mocap_id] = T[:3, 3]
        d.mocap_quat[w.mocap_id] = matrix_to_quat(T[:3, :3])
        d.ctrl[w.hand_actuators] = q

    def _trial(self, wp: Waypoints, i: int, target: str | None, target_given: bool = True) -> GraspRecord:
        cfg, w, m = self.config, self.world, self.world.model
        pose = self.check_pose(wp.T_grasp[i], wp.q_grasp[i])
        d = self._data()
        names = w.object_names
        self._reset(d, wp.T_pre[i], wp.q_pre[i])
        mujoco.mj_kinematics(m, d)
        clearance = hand_scene_clearance(w, d)
        rec = GraspRecord(
            i,
            False,
            None,
            cfg.mode,
            target,
            clearance,
            grasp_penetration_m=pose.penetration_m,
            grasp_penetration_with=pose.penetration_with,
            self_penetration_m=pose.self_penetration_m,
            self_penetration_links=list(pose.self_pair or ()),
            target_inferred=not target_given,
        )
        lo, hi = cfg.fingertip_ratio_min, cfg.fingertip_ratio_max
        rec.open_along_m = wp.open_move.along_m[i].tolist()
        rec.open_ok = bool(np.all(wp.open_move.ok(lo, hi)[i]))
        rec.squeeze_along_m = wp.squeeze_move.along_m[i].tolist()
        rec.squeeze_error_m = wp.squeeze_move.error_m[i].tolist()
        rec.squeeze_ok = bool(np.all(wp.squeeze_move.ok(lo, hi)[i]))
        protocol = cfg.mode == "protocol"
        limits = (
            ("grasp_penetration", pose.penetration_m, cfg.grasp_penetration_max_m),
            ("self_collision", pose.self_penetration_m, cfg.self_penetration_max_m),
        )
        for reason, depth, limit in limits if not protocol else ():
            if limit is not None and depth > limit:
                rec.reason = reason
                return rec
        if clearance < cfg.pregrasp_clearance_m:
            rec.reason = "pregrasp_collision"
            return rec
        # As the original: set the state, step twice, set it again.
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, 2)
        self._reset(d, wp.T_pre[i], wp.q_pre[i])
        mujoco.mj_forward(m, d)
        lift_force = np.zeros((len(w.object_body), 6))
        lift_force[:, 2] = w.object_mass * -m.opt.gravity[2]
        ob = w.object_body
        dofs = (w.object_dof_adr[:, None] + np.arange(6)).ravel()
        phases = [
            (cfg.steps_cover, wp.T_pre[i], wp.T_grasp[i], wp.q_pre[i], wp.q_pre[i]),
            (cfg.steps_close, wp.T_grasp[i], wp.T_grasp[i], wp.q_pre[i], wp.q_grasp[i]),
            (cfg.steps_squeeze, wp.T_grasp[i], wp.T_grasp[i], wp.q_grasp[i], wp.q_squeeze[i]),
            (cfg.steps_lift, wp.T_grasp[i], wp.T_lift[i], wp.q_squeeze[i], wp.q_squeeze[i]),
        ]
        z0 = self.object_z0
        max_rise = np.zeros(len(ob))
        wrist = self._carriage(wp.T_pre[i])
        for k, (n, Ta, Tb, qa, qb) in enumerate(phases):
            lifting = k == 3
            if protocol:
                d.xfrc_applied[ob] = 0.0 if lifting else lift_force
            for s in range(1, n + 1):
                a = s / n
                d.ctrl[w.hand_actuators] = (1 - a) * qa + a * qb
                self._control_step(d, wrist, (1 - a) * Ta[:3, 3] + a * Tb[:3, 3])
                if protocol and not lifting:
                    d.qvel[dofs] = 0.0
                if lifting:
                    max_rise = np.maximum(max_rise, d.xpos[ob, 2] - z0)
            if k == 2:
                rec.contacts_after_squeeze = _count_hand_object_contacts(w, d)
        rec.contacts_after_lift = _count_hand_object_contacts(w, d)
        if self._diverged(d):
            rec.reason = "unstable"
            return rec
        rise = d.xpos[ob, 2] - z0
        rec.lift_height_m = {nm: float(r) for nm, r in zip(names, rise)}
        rec.lifted_objects = [nm for nm, r in zip(names, rise) if r > cfg.success_height_m]
        rec.target_lifted = target in rec.lifted_objects
        checks = self._hold(d, wp.T_lift[i], wp.q_squeeze[i], rec, wrist) if rec.lifted_objects else {}
        if protocol and rec.target_inferred:
            rec.held = bool(rec.held_objects)
        else:
            rec.held = target in rec.held_objects
        if protocol:
            rec.success = bool(rec.lifted_objects)
            watched = int(np.argmax(max_rise)) if len(ob) else None
        else:
            rec.success = rec.target_lifted and rec.held
            watched = names.index(target) if target is not None else None
        if not rec.success:
            if protocol or not rec.target_lifted:
                if not protocol and rec.lifted_objects:
                    rec.reason = "wrong_object"
                elif watched is not None and max_rise[watched] > _DROP_RISE_M:
                    rec.reason = "dropped"
                else:
                    rec.reason = "not_lifted"
            elif checks is None:
                rec.reason = "unstable"
            elif checks[target].fell(cfg):
                rec.reason = "slipped"
            else:
                rec.reason = "not_held"
        return rec

    def _diverged(self, d: mujoco.MjData) -> bool:
        return not np.all(np.isfinite(d.qpos)) or any(d.warning[k].number > 0 for k in _INSTABILITY_WARNINGS)

    def _carriage(self, T_start: np.ndarray) -> WristCarriage | None:
        """The PD-driven path of the wrist (``EvalConfig.wrist_stiffness_n_m``), at rest at ``T_start``; None: the
        wrist's mocap target is the interpolated waypoint itself."""
        cfg = self.config
        if cfg.wrist_stiffness_n_m is None:
            return None
        return WristCarriage(
            T_start[:3, 3], self.world.hand_mass_kg, cfg.wrist_stiffness_n_m, cfg.wrist_damping_n_s_m, cfg.timestep
        )

    def _control_step(self, d: mujoco.MjData, wrist: WristCarriage | None, goal: np.ndarray) -> None:
        """One control step (``substeps`` physics steps) with the wrist driven towards ``goal`` (3,) [m]."""
        m, mid = self.world.model, self.world.mocap_id
        if wrist is None:
            d.mocap_pos[mid] = goal
            mujoco.mj_step(m, d, self.config.substeps)
            return
        for _ in range(self.config.substeps):
            d.mocap_pos[mid] = wrist.step(goal)
            mujoco.mj_step(m, d)

    def _hold(
        self,
        d: mujoco.MjData,
        T_lift: np.ndarray,
        q: np.ndarray,
        rec: GraspRecord,
        wrist: WristCarriage | None = None,
    ) -> dict[str, HoldCheck] | None:
        """Hold at the lifted pose, then run the held check on every lifted object and fill the
        record's hold fields. Returns the checks by name, or None when the simulation diverged
        during the hold (then nothing is held)."""
        cfg, w, m = self.config, self.world, self.world.model
        names = w.object_names
        idx = [names.index(nm) for nm in rec.lifted_objects]
        mujoco.mj_forward(m, d)  # poses of the current state (mj_step leaves them one step behind)
        start = {o: object_in_hand(w, d, o) for o in idx}
        d.ctrl[w.hand_actuators] = q
        for _ in range(cfg.steps_hold):
            self._control_step(d, wrist, T_lift[:3, 3])
        if self._diverged(d):
            return None
        mujoco.mj_forward(m, d)  # contacts and velocities of the final state
        checks = {}
        for o in idx:
            c = checks[names[o]] = check_hold(w, d, o, start[o], float(self.object_z0[o]))
            rec.hold_parts[names[o]] = list(c.parts)
            rec.hold_speed_m_s[names[o]] = c.speed_m_s
            rec.hold_slip_m[names[o]] = c.slip_m
            if c.held(cfg):
                rec.held_objects.append(names[o])
        return checks


def evaluate_grasps(scene: Scene, grasps: GraspSet, config: EvalConfig | None = None) -> EvalResult:
    """Evaluate a grasp set in a scene (convenience wrapper around :class:`Evaluator`)."""
    return Evaluator(scene, grasps.hand, config).evaluate(grasps)
