"""The evaluation world: table plane, scene objects and a floating, position-controlled hand.

The hand's root keeps its free joint and is welded to a mocap body (identity relative pose);
moving the mocap body drives the wrist, so any wrist rotation works without Euler-angle
joints. The evaluator moves the mocap body along a PD-driven carriage (``sim_eval.wrist``), as the
original's PD base follows its waypoints. Hand bodies get gravity compensation (no gravity on the
hand). Finger joints are driven by position servos with the spec's gains and torque limit.

Collision bits (contype / conaffinity): table 1 / 6, hand 2 / 5, objects 4 / 3 in protocol
mode (objects ignore each other, as in the original) and 4 / 7 in strict mode. In protocol mode the hand
never collides with itself (self-collision is off in the original too); in strict mode with
``EvalConfig.finger_collision`` links of different fingers collide (hand bit 8, every other pair of hand bodies
excluded).

The hand also carries ``kinematics.cover``'s geoms (its collision geoms grown to contain the visual meshes;
contype = conaffinity = 0: never simulated), which the grasp-pose check (``sim_eval.pose_check``) measures on.
"""

import functools
from dataclasses import dataclass, field

import mujoco
import numpy as np

from cadgrasp.errors import SimulationError
from cadgrasp.kinematics.cover import COVER_PREFIX, add_cover_geoms
from cadgrasp.kinematics.mjcf import load_hand_spec
from cadgrasp.kinematics.spec import HandSpec
from cadgrasp.scenes.mjcf_scene import add_objects, add_table, object_bodies, set_object_masses
from cadgrasp.sim_eval.config import EvalConfig
from cadgrasp.sim_eval.pose_check import rest_overlaps, self_collision_pairs
from cadgrasp.structures import Scene

HAND_PREFIX = "hand/"
HAND_PARTS = ("palm", "thumb", "fingers")
"""The hand parts of the held check: a body belongs to the part whose ``HandSpec`` link group
(``palm_links``, ``thumb_links``, ``finger_links``) lists it; a body no group lists counts as
palm (mounts and covers are rigid with the wrist). All non-thumb fingers form one part."""


@dataclass
class EvalWorld:
    """A compiled evaluation model and the indices the evaluator needs."""

    model: mujoco.MjModel
    scene: Scene
    hand: HandSpec
    config: EvalConfig
    object_body: np.ndarray
    """(O,) body ids of the scene objects."""
    object_qpos_adr: np.ndarray
    """(O,) qpos address of each object's free joint."""
    object_dof_adr: np.ndarray
    """(O,) dof address of each object's free joint."""
    object_mass: np.ndarray
    """(O,) [kg] after rescaling."""
    object_geoms: list[np.ndarray]
    """Per object, its geom ids."""
    table_geom: int
    hand_geoms: np.ndarray
    geom_part: np.ndarray
    """(ngeom,) index into HAND_PARTS of every hand geom, -1 for every other geom."""
    hand_root_body: int
    hand_root_qpos_adr: int
    hand_root_dof_adr: int
    hand_joint_qpos_adr: np.ndarray
    """(J,) in the spec's joint order."""
    hand_actuators: np.ndarray
    """(J,) actuator ids in the spec's joint order."""
    mocap_id: int
    hand_mass_kg: float = 0.0
    """Total mass of the hand's bodies [kg]: the PD-driven wrist's carriage (``EvalConfig.wrist_stiffness_n_m``)."""
    check_geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    """Hand geoms of the grasp-pose check: the collision geoms and the cover geoms (``kinematics.cover``)."""
    object_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))
    """(P, 2) (check geom, object geom) pairs of the grasp-pose penetration check."""
    self_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))
    """(P, 2) check-geom pairs of the self-collision check (``pose_check.self_collision_pairs``)."""

    @property
    def object_names(self) -> list[str]:
        return self.scene.object_names()


def _prepare_hand(hand: HandSpec, cfg: EvalConfig) -> mujoco.MjSpec:
    hs = load_hand_spec(hand)
    # attach() keeps the parent's options; matching them here avoids MuJoCo's conflict warning.
    hs.option.impratio = 10.0
    hs.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    hs.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    hs.option.timestep = cfg.timestep
    solref = [cfg.solref_timeconst, 1.0]
    for g in hs.geoms:
        g.contype, g.conaffinity = 2, 5
        g.friction = [cfg.hand_friction, 0.005, 0.0001]
        g.priority = 1  # MuJoCo then uses the hand's friction for every pair it is in
        g.solref = solref
        g.solimp = [0.95, 0.99, 0.001, 0.5, 2.0]
    for b in hs.bodies:
        if b.name != "world":
            b.gravcomp = 1.0
    for j in hs.joints:
        if j.type == mujoco.mjtJoint.mjJNT_HINGE:
            j.armature = hand.gains.armature
            j.damping = [0.0, 0.0, 0.0]
            j.frictionloss = 0.0
    g = hand.gains
    for a in hs.actuators:
        a.gainprm = [g.kp] + [0.0] * 9
        a.biasprm = [0.0, -g.kp, -g.kv] + [0.0] * 7
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-g.effort * cfg.finger_effort_scale, g.effort * cfg.finger_effort_scale]
    for s in list(hs.sensors):
        hs.delete(s)
    for k in list(hs.keys):
        hs.delete(k)
    if cfg.mode == "strict" and cfg.finger_collision:
        _let_fingers_collide(hs, hand)
    add_cover_geoms(hs, hand)
    return hs


def _let_fingers_collide(hs: mujoco.MjSpec, hand: HandSpec) -> None:
    """Links of different fingers collide (bit 8 on every hand geom; MuJoCo already skips parent and child), and
    every other pair of hand bodies (the same finger, or the palm) is excluded."""
    for g in hs.geoms:
        g.contype |= 8
        g.conaffinity |= 8
    names = [b.name for b in hs.bodies if b.name != "world"]
    finger = {n: hand.finger_index(n) for n in names}
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            if finger[a] == finger[b] or finger[a] < 0 or finger[b] < 0:
                hs.add_exclude(bodyname1=a, bodyname2=b)


@functools.lru_cache(maxsize=8)
def _hand_self_pairs(hand: HandSpec) -> np.ndarray:
    """(P, 2) self-collision pairs (``pose_check.self_collision_pairs``, less the rest-pose overlaps) in the hand's
    own geom numbering: they depend on the hand alone, so they are found once, on the hand compiled by itself, and
    every evaluation world shifts them to where its hand's geoms start."""
    m = _prepare_hand(hand, EvalConfig()).compile()
    finger_of_body = {b: hand.finger_index(m.body(b).name) for b in range(1, m.nbody)}
    pairs = self_collision_pairs(m, np.arange(m.ngeom), finger_of_body)
    joints = [m.joint(n).id for n in hand.joint_names]
    lo, hi = m.jnt_range[joints].T
    rest = [np.clip(np.zeros(len(joints)), lo, hi), np.clip(np.asarray(hand.default_open_q), lo, hi)]
    return pairs[~rest_overlaps(m, pairs, m.jnt_qposadr[joints], rest)]


def build_world(scene: Scene, hand: HandSpec, cfg: EvalConfig) -> EvalWorld:
    """Compile the evaluation model for one scene and hand."""
    mjs = mujoco.MjSpec()
    mjs.modelname = f"eval_{scene.name}"
    opt = mjs.option
    opt.timestep = cfg.timestep
    opt.gravity = [0.0, 0.0, -9.81]
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    opt.impratio = 10.0
    mjs.compiler.degree = False
    wb = mjs.worldbody
    solref = [cfg.solref_timeconst, 1.0]
    add_table(mjs, scene, contype=1, conaffinity=6, solref=solref)
    add_objects(mjs, scene, contype=4, conaffinity=3 if cfg.mode == "protocol" else 7, solref=solref)
    wb.add_body(name="hand_target", mocap=True)
    frame = wb.add_frame()
    mjs.attach(_prepare_hand(hand, cfg), prefix=HAND_PREFIX, frame=frame)
    mjs.add_equality(
        name="wrist_weld",
        type=mujoco.mjtEq.mjEQ_WELD,
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        name1="hand_target",
        name2=HAND_PREFIX + hand.root_body,
        # anchor (3), relative pos (3), relative quat (4), torquescale, unused: identity relative pose.
        data=[0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0],
        solref=[cfg.solref_timeconst, 1.0],
    )
    try:
        m = mjs.compile()
    except Exception as exc:
        raise SimulationError(f"cannot compile the evaluation world of scene {scene.name!r}: {exc}") from exc

    ob = object_bodies(m, scene)
    jnt = [m.body_jntadr[b] for b in ob]
    masses = np.array([cfg.object_mass if cfg.object_mass is not None else o.mass for o in scene.objects])
    set_object_masses(m, ob, masses)
    root = m.body(HAND_PREFIX + hand.root_body).id
    root_j = m.body_jntadr[root]
    if root_j < 0 or m.jnt_type[root_j] != mujoco.mjtJoint.mjJNT_FREE:
        raise SimulationError(f"hand {hand.name!r}: root body {hand.root_body!r} must have a free joint")
    hand_bodies = {b for b in range(m.nbody) if m.body(b).name.startswith(HAND_PREFIX)}
    check_geoms = np.flatnonzero(np.isin(m.geom_bodyid, list(hand_bodies)))
    cover = np.array([m.geom(g).name.startswith(HAND_PREFIX + COVER_PREFIX) for g in check_geoms], dtype=bool)
    hand_geoms = check_geoms[~cover]
    part_of_link = {n: 0 for n in hand.palm_links} | {n: 1 for n in hand.thumb_links}
    part_of_link |= {n: 2 for n in hand.finger_links}
    geom_part = np.full(m.ngeom, -1, dtype=int)
    for gi in hand_geoms:
        geom_part[gi] = part_of_link.get(m.body(m.geom_bodyid[gi]).name[len(HAND_PREFIX) :], 0)
    jq = np.array([m.jnt_qposadr[m.joint(HAND_PREFIX + n).id] for n in hand.joint_names], dtype=int)
    act_of_joint = {int(m.actuator_trnid[a, 0]): a for a in range(m.nu)}
    acts = []
    for n in hand.joint_names:
        j = m.joint(HAND_PREFIX + n).id
        if j not in act_of_joint:
            raise SimulationError(f"hand {hand.name!r}: joint {n!r} has no position actuator in the MJCF")
        acts.append(act_of_joint[j])
    if np.any(np.diff(check_geoms) != 1):  # attach() appends the hand's geoms in its own order
        raise SimulationError(f"hand {hand.name!r}: its geoms are not contiguous in the evaluation world")
    self_pairs = _hand_self_pairs(hand) + check_geoms[0]
    object_geoms = [np.flatnonzero(m.geom_bodyid == b) for b in ob]
    scene_geoms = np.concatenate(object_geoms) if object_geoms else np.zeros(0, int)
    object_pairs = np.stack(np.meshgrid(check_geoms, scene_geoms, indexing="ij"), -1).reshape(-1, 2)
    return EvalWorld(
        model=m,
        scene=scene,
        hand=hand,
        config=cfg,
        object_body=ob,
        object_qpos_adr=np.array([m.jnt_qposadr[j] for j in jnt], dtype=int),
        object_dof_adr=np.array([m.jnt_dofadr[j] for j in jnt], dtype=int),
        object_mass=np.array(masses),
        object_geoms=object_geoms,
        table_geom=m.geom("table").id,
        hand_geoms=hand_geoms,
        geom_part=geom_part,
        hand_root_body=int(root),
        hand_root_qpos_adr=int(m.jnt_qposadr[root_j]),
        hand_root_dof_adr=int(m.jnt_dofadr[root_j]),
        hand_joint_qpos_adr=jq,
        hand_actuators=np.array(acts, dtype=int),
        mocap_id=int(m.body_mocapid[m.body("hand_target").id]),
        hand_mass_kg=float(m.body_subtreemass[root]),
        check_geoms=check_geoms,
        object_pairs=object_pairs,
        self_pairs=self_pairs,
    )
