"""The held check: is a lifted object held by the hand, or only airborne, balanced or sliding out?

An object is **held** at the end of the hold (``EvalConfig.hold_s`` at the lifted pose) when all of:

* it touches at least ``held_min_parts`` distinct hand parts (``world.HAND_PARTS``: palm, thumb,
  the other fingers together; from the hand spec's link groups), counting MuJoCo contacts between
  its geoms and hand geoms;
* its velocity relative to the hand is below ``held_max_speed_m_s``: the object body origin's
  linear velocity minus the hand root's rigid-body velocity at that point;
* during the hold it moved at most ``held_max_slip_m`` in the hand root frame and it is still
  ``success_height_m`` above its start (it did not fall).

Call :func:`check_hold` on a state whose derived quantities are current (after ``mj_forward``).
"""

from dataclasses import dataclass

import mujoco
import numpy as np

from cadgrasp.sim_eval.config import EvalConfig
from cadgrasp.sim_eval.world import HAND_PARTS, EvalWorld


@dataclass(frozen=True)
class HoldCheck:
    """What the held check measured for one object."""

    parts: tuple[str, ...]
    """Hand parts touching the object, in ``HAND_PARTS`` order."""
    speed_m_s: float
    """Object speed relative to the hand [m/s]."""
    slip_m: float
    """Displacement of the object in the hand root frame since the hold began [m]."""
    rise_m: float
    """Object height above its start at the check [m]."""

    def held(self, cfg: EvalConfig) -> bool:
        return (
            len(self.parts) >= cfg.held_min_parts
            and self.speed_m_s < cfg.held_max_speed_m_s
            and self.slip_m <= cfg.held_max_slip_m
            and self.rise_m > cfg.success_height_m
        )

    def fell(self, cfg: EvalConfig) -> bool:
        """It slid out of the hand or dropped below the lifted height during the hold."""
        return self.slip_m > cfg.held_max_slip_m or self.rise_m <= cfg.success_height_m


def hand_parts_touching(world: EvalWorld, d: mujoco.MjData, obj: int) -> tuple[str, ...]:
    """Hand parts (``HAND_PARTS`` order) with at least one contact on object ``obj`` (its index)."""
    if d.ncon == 0:
        return ()
    g = d.contact.geom[: d.ncon]
    on_obj = np.isin(g, world.object_geoms[obj])
    part = world.geom_part[g]  # (ncon, 2)
    touching = np.concatenate([part[on_obj[:, 1], 0], part[on_obj[:, 0], 1]])
    return tuple(HAND_PARTS[p] for p in sorted(set(touching[touching >= 0].tolist())))


def object_in_hand(world: EvalWorld, d: mujoco.MjData, obj: int) -> np.ndarray:
    """(3,) position [m] of object ``obj``'s body origin in the hand root frame."""
    r = world.hand_root_body
    return d.xmat[r].reshape(3, 3).T @ (d.xpos[world.object_body[obj]] - d.xpos[r])


def speed_relative_to_hand(world: EvalWorld, d: mujoco.MjData, obj: int) -> float:
    """Speed [m/s] of object ``obj``'s body origin relative to the hand's rigid motion there."""
    m, r, b = world.model, world.hand_root_body, world.object_body[obj]
    vr, vb = np.zeros(6), np.zeros(6)  # [angular, linear] at the body origin, world axes
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, r, vr, 0)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, b, vb, 0)
    v_hand_there = vr[3:] + np.cross(vr[:3], d.xpos[b] - d.xpos[r])
    return float(np.linalg.norm(vb[3:] - v_hand_there))


def check_hold(world: EvalWorld, d: mujoco.MjData, obj: int, p_hand_start: np.ndarray, z0: float) -> HoldCheck:
    """Measure object ``obj`` at the end of the hold.

    ``p_hand_start`` (3,): its position in the hand root frame when the hold began [m]
    (:func:`object_in_hand`); ``z0``: its initial height [m]."""
    return HoldCheck(
        parts=hand_parts_touching(world, d, obj),
        speed_m_s=speed_relative_to_hand(world, d, obj),
        slip_m=float(np.linalg.norm(object_in_hand(world, d, obj) - p_hand_start)),
        rise_m=float(d.xpos[world.object_body[obj], 2] - z0),
    )
