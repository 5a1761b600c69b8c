"""Smoke check of one registered hand: compile, simulate, FK against MuJoCo.

Used by ``cadgrasp hands check`` and the test suite.
"""

import time

import mujoco
import numpy as np
import torch

from cadgrasp.geometry.rotations import quat_to_matrix
from cadgrasp.geometry.transforms import make_transform
from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.kinematics.mjcf import load_hand_model
from cadgrasp.kinematics.registry import get_hand
from cadgrasp.kinematics.spec import HandSpec
from cadgrasp.sim_eval.config import EvalConfig
from cadgrasp.sim_eval.world import build_world
from cadgrasp.structures import Scene

MAX_TRACKING_ERROR_RAD = 0.01
"""Largest joint error [rad] allowed 0.5 s after the check's step (halfway to mid-range). Built-in hands
measure 7.8e-7 (LEAP) and 1.2e-8 (Allegro); a hand 0.6 degrees off after half a second would close on
objects late and weak in the evaluator. Gains scaled down 100x measure 0.4-1.7 rad."""
MAX_ROOT_DRIFT_M = 1e-3
"""Largest root displacement [m] from the welded mocap target. Built-in hands: 1.1e-8 m (LEAP), 1.3e-9 m
(Allegro); 1 mm of drift with a still target means the weld or the root's free joint does not hold the hand."""


def fk_max_error(hand: str | HandSpec, n: int = 64, seed: int = 0) -> tuple[float, float]:
    """Max link position error [m] and rotation-matrix entry error of torch FK vs ``mj_kinematics``,
    over n random joint vectors within the limits and random root poses (float64)."""
    hm = HandModel(hand, dtype=torch.float64)
    m = hm.mj_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    lo, hi = hm.q_lower.numpy(), hm.q_upper.numpy()
    q = rng.uniform(lo, hi, (n, len(lo)))
    pos = rng.uniform(-0.5, 0.5, (n, 3))
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    T = np.stack([make_transform(quat_to_matrix(qu), p) for qu, p in zip(quat, pos)])
    with torch.no_grad():
        P = hm.forward_kinematics(torch.tensor(q), torch.tensor(T)).numpy()
    root_j = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE][0]
    ra = m.jnt_qposadr[root_j]
    adr = [m.jnt_qposadr[m.joint(name).id] for name in hm.spec.joint_names]
    bodies = [lk.body_id for lk in hm.links]
    perr = rerr = 0.0
    for i in range(n):
        d.qpos[ra : ra + 3] = pos[i]
        d.qpos[ra + 3 : ra + 7] = quat[i]
        d.qpos[adr] = q[i]
        mujoco.mj_kinematics(m, d)
        perr = max(perr, float(np.abs(P[i, :, :3, 3] - d.xpos[bodies]).max()))
        rerr = max(rerr, float(np.abs(P[i, :, :3, :3] - d.xmat[bodies].reshape(-1, 3, 3)).max()))
    return perr, rerr


def check_hand(hand: str | HandSpec, sim_seconds: float = 1.0, fk_samples: int = 64) -> dict:
    """Compile the hand, simulate it floating in the evaluator world (hold the open pose, then a joint step),
    compare FK; returns a report whose ``problems`` list every failed check (``ok`` when empty)."""
    spec = get_hand(hand)
    problems: list[str] = []
    t0 = time.perf_counter()
    m = load_hand_model(spec)
    compile_s = time.perf_counter() - t0
    hm = HandModel(spec, dtype=torch.float64)
    lo, hi = hm.q_lower.numpy(), hm.q_upper.numpy()
    q0 = np.asarray(spec.default_open_q)
    if np.any(q0 < lo - 1e-9) or np.any(q0 > hi + 1e-9):
        problems.append("default_open_q is outside the joint limits")
    licence = None
    if spec.asset is not None:
        lic = spec.mjcf_path().parent / "LICENSE"
        licence = str(lic) if lic.is_file() else None
        if licence is None:
            problems.append(f"no LICENSE next to {spec.mjcf_path()}")
    for name in spec.thumb_links + spec.finger_links + spec.palm_links:
        if name not in hm.link_names:
            problems.append(f"link group member {name!r} is not a body of the MJCF")
    fk_pos, fk_rot = fk_max_error(spec, n=fk_samples)
    if fk_pos > 1e-5:
        problems.append(f"FK disagrees with MuJoCo by {fk_pos:.2e} m")
    # Simulate: hand floating (welded to a still mocap target) in the evaluator world. The hand has gravity
    # compensation, so holding the open pose alone loads the servos with nothing: the second half steps every
    # joint halfway from the open pose towards its mid-range, which a servo with usable gains settles.
    world = build_world(Scene([], name="empty"), spec, EvalConfig())
    wm = world.model
    d = mujoco.MjData(wm)
    d.mocap_pos[world.mocap_id] = [0, 0, 0.5]
    a = world.hand_root_qpos_adr
    d.qpos[a : a + 3] = [0, 0, 0.5]
    d.qpos[world.hand_joint_qpos_adr] = q0
    q_step = q0 + 0.5 * ((lo + hi) / 2 - q0)
    nstep = int(round(sim_seconds / 2 / wm.opt.timestep))
    drift = 0.0
    for target in (q0, q_step):
        d.ctrl[world.hand_actuators] = target
        mujoco.mj_step(wm, d, nstep)
        drift = max(drift, float(np.linalg.norm(d.qpos[a : a + 3] - [0, 0, 0.5])))
    warnings = {
        mujoco.mjtWarning(i).name: int(d.warning[i].number) for i in range(len(d.warning)) if d.warning[i].number
    }
    if warnings:
        problems.append(f"MuJoCo warnings during simulation: {warnings}")
    if not np.all(np.isfinite(d.qpos)):
        problems.append("simulation produced NaN")
    err = np.abs(d.qpos[world.hand_joint_qpos_adr] - q_step)
    track = float(err.max())
    if not track <= MAX_TRACKING_ERROR_RAD:
        problems.append(
            f"joint {spec.joint_names[int(np.nanargmax(err))]!r} is {track:.3g} rad off its target "
            f"{sim_seconds / 2:g} s after a step (limit {MAX_TRACKING_ERROR_RAD} rad): the servo gains "
            f"(kp {spec.gains.kp}, kv {spec.gains.kv}, effort {spec.gains.effort}) are too weak or unstable"
        )
    if not drift <= MAX_ROOT_DRIFT_M:
        problems.append(
            f"the root drifted {drift:.3g} m from its welded target (limit {MAX_ROOT_DRIFT_M} m): check the root "
            "body's free joint and the hand's masses"
        )
    return {
        "hand": spec.name,
        "ok": not problems,
        "problems": problems,
        "mjcf": str(spec.mjcf_path()),
        "licence_file": licence,
        "num_joints": spec.num_joints,
        "joint_names": list(spec.joint_names),
        "joint_lower": lo.tolist(),
        "joint_upper": hi.tolist(),
        "num_links": len(hm.links),
        "num_collision_geoms": int(m.ngeom),
        "compile_s": compile_s,
        "fk_max_error_m": fk_pos,
        "fk_max_rotation_error": fk_rot,
        "fk_samples": fk_samples,
        "sim_seconds": 2 * nstep * wm.opt.timestep,
        "sim_step_rad": float(np.abs(q_step - q0).max()),
        "sim_warnings": warnings,
        "sim_joint_tracking_error_rad": track,
        "sim_root_drift_m": drift,
        "max_tracking_error_rad": MAX_TRACKING_ERROR_RAD,
        "max_root_drift_m": MAX_ROOT_DRIFT_M,
    }
