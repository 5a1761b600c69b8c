"""Evaluator settings. Defaults mirror the DexGraspNet 2.0 lift protocol used for the paper's numbers."""

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from cadgrasp.errors import ConfigError

MODES = ("protocol", "strict")


@dataclass(frozen=True)
class EvalConfig:
    mode: str = "protocol"
    """``protocol``: as published (objects do not collide with each other, object gravity off and
    velocities zeroed until the squeeze is done, any object lifted counts). ``strict``: objects
    collide, gravity always on, the grasp's target object must be lifted and held."""
    control_hz: float = 60.0
    """Waypoint interpolation rate [Hz] (the original's env_hz)."""
    substeps: int = 8
    """Physics steps per control step (timestep = 1 / (control_hz * substeps) = 2.08 ms)."""
    steps_cover: int = 40
    """Control steps pre-grasp -> cover (wrist to the grasp pose, fingers open)."""
    steps_close: int = 20
    """Cover -> grasp joints."""
    steps_squeeze: int = 20
    """Grasp -> squeeze."""
    steps_lift: int = 60
    """Squeeze -> lifted."""
    pregrasp_open_m: float = 0.025
    """Fingertips moved outward along their normals at the pre-grasp [m]."""
    pregrasp_backoff_m: float = 0.10
    """Wrist backed off along palm +z at the pre-grasp [m]."""
    squeeze_m: float = 0.03
    """Fingertip targets moved inward (parallel to the palm) for the squeeze [m]."""
    lift_m: float = 0.20
    lift_along_approach_max_deg: float = 60.0
    """Lift back along the approach axis when it is within this angle of gravity, else straight up."""
    success_height_m: float = 0.03
    """An object must end the lift this much above its start [m] to count as lifted."""
    hold_s: float = 0.5
    """Hold at the lifted pose after the lift [s] (wrist still, fingers at the squeeze targets;
    rounded to whole control steps, 30 at 60 Hz). Not part of the original protocol: it lets an
    object that is only flung or balanced fall (free fall drops 1.2 m in 0.5 s) or settle before
    the held check. 0 judges ``held`` at the end of the lift."""
    held_min_parts: int = 2
    """A held object touches at least this many distinct hand parts (palm / thumb / fingers, from
    the hand spec's link groups) at the end of the hold."""
    held_max_speed_m_s: float = 0.02
    """A held object's velocity relative to the hand (its body origin against the hand root's
    rigid motion) is below this at the end of the hold [m/s]."""
    held_max_slip_m: float = 0.01
    """A held object moves at most this in the hand root frame during the hold [m] (it did not
    fall or slide out), and is still ``success_height_m`` above its start at the end."""
    fingertip_ratio_min: float = 0.5
    """The opening / squeeze solve is flagged (``open_ok`` / ``squeeze_ok`` False) when a fingertip
    moves less than this fraction of the request along the requested direction (negative: the
    wrong way). Reported only; the verdict does not use it."""
    fingertip_ratio_max: float = 1.5
    """... or more than this fraction of it."""
    pregrasp_clearance_m: float = 0.0
    """Minimum hand-scene distance at the pre-grasp [m] (protocol: 0, touching is allowed)."""
    hand_friction: float = 0.6
    """Effective sliding friction of every hand-object and hand-table contact pair. IsaacGym
    averages hand 0.2 and object 1.0 to 0.6; MuJoCo would take the max (1.0). cadgrasp sets the
    pair value explicitly: hand geoms get this friction and a higher geom priority, so MuJoCo uses
    it for every pair the hand is in. Object-table pairs use the object friction (1.0)."""
    object_mass: float | None = 0.1
    """Every object's mass [kg]; None keeps the scene file's masses."""
    solref_timeconst: float = 0.005
    """Contact and weld stiffness time constant [s] (MuJoCo solref[0])."""
    wrist_stiffness_n_m: float | None = field(default=800.0, metadata={"legacy": None})
    """The wrist follows its waypoints as the original's PD-driven base does (IsaacGym drive stiffness 800,
    damping 20 on its 6 virtual joints): the weld's mocap target is a carriage of the hand's mass pulled towards
    the interpolated waypoint by this spring [N/m] (``wrist_damping_n_s_m``: its damper), so the wrist starts and
    stops each phase smoothly (LEAP: 33 rad/s, damping ratio 0.41; it trails a 0.2 m/s lift by ~5 mm). The
    rotation, the same at every waypoint, stays stiff, as the original's 800 N·m/rad on the hand's small
    inertia. None: the mocap target is the waypoint itself (a stiff 5 ms weld: the wrist jumps to 0.2 m/s at the
    start of the lift, which shakes out borderline grasps; the evaluator's wrist before the PD drive, and what synthesis
    validation still uses, docs/evaluator.md)."""
    wrist_damping_n_s_m: float = field(default=20.0, metadata={"legacy": 20.0})
    """The carriage's damper [N·s/m] (the original's drive damping); unused when ``wrist_stiffness_n_m`` is None."""
    grasp_penetration_max_m: float | None = field(default=0.002, metadata={"legacy": None})
    """Strict mode fails a grasp whose hand, at the commanded grasp pose, penetrates an object or the table by
    more than this [m] (reason ``grasp_penetration``; measured on geometry covering the real links,
    ``sim_eval.pose_check``). Protocol mode only reports the depth. None: not checked (the rule before)."""
    self_penetration_max_m: float | None = field(default=0.001, metadata={"legacy": None})
    """Strict mode fails a grasp whose links of different fingers, or a finger and the palm, penetrate each other
    by more than this [m] at the commanded grasp pose (reason ``self_collision``). None: not checked."""
    finger_collision: bool = field(default=True, metadata={"legacy": False})
    """Strict mode's simulation lets links of different fingers collide with each other (protocol mode never
    does, as the original). False: the hand passes through itself (the rule before)."""
    finger_effort_scale: float = field(default=1.0, metadata={"legacy": 1.0})
    """Every finger servo's torque limit is the hand's ``ActuatorGains.effort`` times this. The squeeze force is set
    by that limit (the servos saturate), so :data:`GENTLE_EFFORT_SCALE` asks whether a grasp still holds when the
    hand squeezes gently."""
    n_workers: int | None = None
    """Threads for batch evaluation; None = all cores."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("EvalConfig", "mode", self.mode, f"use one of {MODES}")
        for k in ("control_hz", "lift_m", "success_height_m", "hand_friction", "solref_timeconst"):
            if getattr(self, k) <= 0:
                raise ConfigError("EvalConfig", k, getattr(self, k), "must be > 0")
        for k in ("hold_s", "held_max_slip_m"):
            if getattr(self, k) < 0:
                raise ConfigError("EvalConfig", k, getattr(self, k), "must be >= 0")
        if self.held_max_speed_m_s <= 0:
            raise ConfigError("EvalConfig", "held_max_speed_m_s", self.held_max_speed_m_s, "must be > 0 [m/s]")
        if not 0 <= self.fingertip_ratio_min < 1 < self.fingertip_ratio_max:
            raise ConfigError(
                "EvalConfig",
                "fingertip_ratio_min/max",
                (self.fingertip_ratio_min, self.fingertip_ratio_max),
                "need 0 <= fingertip_ratio_min < 1 < fingertip_ratio_max",
            )
        for k in ("substeps", "steps_cover", "steps_close", "steps_squeeze", "steps_lift", "held_min_parts"):
            if getattr(self, k) < 1:
                raise ConfigError("EvalConfig", k, getattr(self, k), "must be an integer >= 1")
        if self.wrist_stiffness_n_m is not None and not self.wrist_stiffness_n_m > 0:
            raise ConfigError(
                "EvalConfig", "wrist_stiffness_n_m", self.wrist_stiffness_n_m, "must be > 0 [N/m], or None (stiff)"
            )
        if not self.wrist_damping_n_s_m >= 0:
            raise ConfigError("EvalConfig", "wrist_damping_n_s_m", self.wrist_damping_n_s_m, "must be >= 0 [N s/m]")
        for k in ("grasp_penetration_max_m", "self_penetration_max_m"):
            v = getattr(self, k)
            if v is not None and not (np.isfinite(v) and v >= 0):
                raise ConfigError("EvalConfig", k, v, "must be a finite depth >= 0 [m], or None (not checked)")
        if not (np.isfinite(self.finger_effort_scale) and self.finger_effort_scale > 0):
            raise ConfigError("EvalConfig", "finger_effort_scale", self.finger_effort_scale, "must be > 0")
        if self.object_mass is not None and self.object_mass <= 0:
            raise ConfigError(
                "EvalConfig", "object_mass", self.object_mass, "must be > 0 [kg], or None to keep the scene's masses"
            )

    @property
    def steps_hold(self) -> int:
        """Control steps of the hold (``hold_s`` rounded to the control rate)."""
        return round(self.hold_s * self.control_hz)

    @property
    def timestep(self) -> float:
        """Physics timestep [s]."""
        return 1.0 / (self.control_hz * self.substeps)

    def to_dict(self) -> dict:
        return asdict(self)


GENTLE_EFFORT_SCALE = 0.4
"""``finger_effort_scale`` of a gentle squeeze: LEAP's 0.95 N m limit becomes 0.38 N m, about 4 N at a fingertip
0.1 m from its knuckle (a firm squeeze is the full limit, about 9 N there)."""


def gentle_squeeze(config: "EvalConfig") -> "EvalConfig":
    """``config`` with the fingers squeezing gently (:data:`GENTLE_EFFORT_SCALE`)."""
    return replace(config, finger_effort_scale=GENTLE_EFFORT_SCALE)


def legacy_rules(config: "EvalConfig") -> "EvalConfig":
    """``config`` under the judge's rules before the grasp-pose checks: no penetration or self-collision limit at
    the grasp pose, fingers passing through each other in strict mode. Benchmarks report both rules side by side."""
    return replace(config, grasp_penetration_max_m=None, self_penetration_max_m=None, finger_collision=False)


def eval_settings(config: "EvalConfig | None" = None) -> dict:
    """The evaluator's settings as a benchmark records them: ``{mode: every field}`` for both modes of ``config``
    (default :class:`EvalConfig`), the wrist included; ``n_workers`` is left out (it changes speed, not verdicts)."""
    base = config or EvalConfig()
    out = {}
    for mode in MODES:
        d = asdict(replace(base, mode=mode))
        d.pop("n_workers", None)
        out[mode] = d
    return out
