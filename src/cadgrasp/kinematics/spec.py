"""Hand specs: the small amount of per-hand knowledge the rest of cadgrasp needs.

A ``HandSpec`` says where the MJCF comes from, the one joint order used for
every q vector, limits and defaults, which links are thumb / other fingers /
palm, the fingertips (for the squeeze), the actuator gains used by the
evaluator, and ``T_root_palm``, which aligns the hand's root body with the
common palm convention (x: towards the fingers, y: towards the thumb of a
right hand, z: back of the hand, so the grasping side is palm -z; origin at
the centre of the palm's grasping-side surface, as for LEAP). Code above the
hand layer works in the palm frame and is hand-agnostic.

Register another MJCF hand with :func:`register_hand` (see ``docs/hands.md``).
"""

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from cadgrasp.assets import ensure_asset
from cadgrasp.errors import CadGraspError, UnknownNameError


@dataclass(frozen=True)
class Fingertip:
    """A fingertip contact point and its inward normal, both in the frame of ``body``."""

    body: str
    point: tuple[float, float, float]
    """Pad point [m] in the body frame."""
    normal: tuple[float, float, float]
    """Unit inward normal (towards the object when the finger closes) in the body frame."""


@dataclass(frozen=True)
class ActuatorGains:
    """Position-servo gains the evaluator gives every finger joint."""

    kp: float
    """Stiffness [N m / rad]."""
    kv: float
    """Damping [N m s / rad]."""
    effort: float
    """Torque limit [N m] (LEAP's URDF: 0.95)."""
    armature: float
    """Reflected rotor inertia [kg m^2], which keeps the stiff servo stable at the physics step."""


@dataclass(frozen=True, eq=False)
class HandSpec:
    """Everything cadgrasp needs to know about one hand. See module docstring."""

    name: str
    mjcf: str
    """MJCF path: relative to the asset's cache folder when ``asset`` is set, else absolute."""
    root_body: str
    """Body carrying the free joint; its frame is the 'wrist' of the grasp files."""
    joint_names: tuple[str, ...]
    """The one joint order of every q vector (J joints)."""
    default_open_q: tuple[float, ...]
    """Open pre-shape [rad], in ``joint_names`` order."""
    thumb_links: tuple[str, ...]
    finger_links: tuple[str, ...]
    """Links of the other fingers."""
    palm_links: tuple[str, ...]
    fingertips: tuple[Fingertip, ...]
    """Thumb first, then the other fingers."""
    finger_chains: tuple[tuple[str, ...], ...]
    """Per finger, its links from base to tip (same order as ``fingertips``)."""
    T_root_palm: tuple[tuple[float, ...], ...]
    """4x4 pose of the common palm frame in the root-body frame."""
    gains: ActuatorGains
    asset: str | None = None
    """Name of the pinned asset (``cadgrasp.assets.ASSETS``) holding the MJCF, if any."""
    mjcf_fixes: tuple[Callable[[mujoco.MjSpec], None], ...] = field(default_factory=tuple)
    """Edits applied to the parsed MjSpec before compiling (for defects a text patch cannot fix)."""
    description: str = ""

    def __post_init__(self) -> None:
        J = len(self.joint_names)
        if len(set(self.joint_names)) != J:
            raise CadGraspError(f"hand {self.name!r}: duplicate joint names in {self.joint_names}")
        if len(self.default_open_q) != J:
            raise CadGraspError(
                f"hand {self.name!r}: default_open_q has {len(self.default_open_q)} values, "
                f"expected one per joint ({J})"
            )
        T = np.asarray(self.T_root_palm, dtype=float)
        if T.shape != (4, 4) or abs(np.linalg.det(T[:3, :3]) - 1) > 1e-6:
            raise CadGraspError(f"hand {self.name!r}: T_root_palm must be a 4x4 rigid transform")
        if len(self.finger_chains) != len(self.fingertips):
            raise CadGraspError(f"hand {self.name!r}: one finger chain per fingertip is required")
        for tip, chain in zip(self.fingertips, self.finger_chains):
            if chain[-1] != tip.body:
                raise CadGraspError(f"hand {self.name!r}: chain {chain} must end at {tip.body!r}")
            if abs(np.linalg.norm(tip.normal) - 1) > 1e-6:
                raise CadGraspError(f"hand {self.name!r}: fingertip normal of {tip.body!r} is not unit")

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def T_root_palm_np(self) -> np.ndarray:
        return np.asarray(self.T_root_palm, dtype=np.float64)

    def mjcf_path(self) -> Path:
        """Absolute MJCF path, fetching the pinned asset on first use."""
        if self.asset is None:
            return Path(self.mjcf)
        return ensure_asset(self.asset) / self.mjcf

    def finger_index(self, body: str) -> int:
        """Index of the finger chain (``finger_chains``) the body is on, -1 for the palm (a body on no chain)."""
        for k, chain in enumerate(self.finger_chains):
            if body in chain:
                return k
        return -1

    def joint_index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise UnknownNameError(f"joint of hand {self.name!r}", name, self.joint_names) from None

    def q_from_dict(self, joints: dict[str, float], where: str = "joints") -> np.ndarray:
        """Dict name -> angle [rad] to a (J,) vector in ``joint_names`` order; all joints required."""
        unknown = [k for k in joints if k not in self.joint_names]
        if unknown:
            raise UnknownNameError(f"joint of hand {self.name!r} in {where}", unknown[0], self.joint_names)
        missing = [n for n in self.joint_names if n not in joints]
        if missing:
            raise CadGraspError(f"{where}: missing joints {missing} of hand {self.name!r}")
        return np.array([float(joints[n]) for n in self.joint_names])

    def q_to_dict(self, q: np.ndarray) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.joint_names, np.asarray(q).tolist())}
