"""Evaluator throughput: grasp trials per hour for a hand among N objects.

The scene is a ring of N copies of the bundled box (radius 0.25 m); each trial runs the
bundled hand-designed grasp translated onto one of the boxes, so every trial simulates the
full pre-grasp -> lift sequence (hand plus N objects). Wall time includes waypoint
computation, the grasp-pose check and the pre-grasp collision check. ``us_per_physics_step`` times
``mj_step`` alone on the same world (one thread), so a slow machine shows whether the physics itself is slow.
With ``verdicts`` (a dataset folder) every stored grasp there is judged again in the benchmark's mode: a stored
grasp was kept as a success, so the fraction that still succeeds is the judge's agreement with the verdicts it
was kept under.
"""

import time
from dataclasses import dataclass, field

import numpy as np

from cadgrasp.bench.device import device_info
from cadgrasp.errors import ConfigError, InputError
from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.kinematics.registry import DEFAULT_HAND
from cadgrasp.sim_eval import EvalConfig, Evaluator
from cadgrasp.structures import GraspSet, Scene, SceneObject


@dataclass(frozen=True)
class EvalBenchConfig:
    """Settings of ``cadgrasp bench eval``."""

    hand: str = DEFAULT_HAND
    """Hand whose bundled box grasp is simulated (a hand with a grasp in cadgrasp.examples.BOX_GRASPS)."""
    num_objects: int = 10
    """Boxes in the ring scene (each trial grasps one; all are simulated)."""
    trials: int = 40
    """Timed grasp trials (after one untimed warm-up trial)."""
    ring_radius_m: float = 0.25
    """Radius of the ring of boxes [m]."""
    evaluator: EvalConfig = field(default_factory=EvalConfig)
    """The evaluator (mode, worker threads, protocol)."""
    verdicts: str | None = None
    """A dataset folder (e.g. data/test) whose stored grasps are judged again: ``verdict_agreement`` is the
    fraction that still succeeds. None: not measured."""

    def __post_init__(self) -> None:
        for name in ("num_objects", "trials"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError("EvalBenchConfig", name, v, "must be an integer >= 1")
        if self.hand not in BOX_GRASPS:
            raise ConfigError(
                "EvalBenchConfig",
                "hand",
                self.hand,
                f"needs a bundled box grasp; hands with one: {', '.join(BOX_GRASPS)}",
            )
        if not self.ring_radius_m > 0:
            raise ConfigError("EvalBenchConfig", "ring_radius_m", self.ring_radius_m, "must be a positive length [m]")


def ring_scene(n_objects: int, radius: float = 0.25) -> tuple[Scene, np.ndarray]:
    base = load_scene(BOX_SCENE).objects[0]
    objs, offsets = [], []
    for k in range(n_objects):
        a = 2 * np.pi * k / n_objects
        p = np.array([radius * np.cos(a), radius * np.sin(a), base.position[2]])
        objs.append(SceneObject(f"box{k}", base.asset, p, base.quat_wxyz.copy()))
        offsets.append(p - base.position)
    return Scene(objs, name=f"ring{n_objects}"), np.array(offsets)


def bench_evaluator(config: EvalBenchConfig | None = None) -> dict:
    c = config or EvalBenchConfig()
    hand, n_objects, trials, cfg = c.hand, c.num_objects, c.trials, c.evaluator
    scene, offsets = ring_scene(n_objects, c.ring_radius_m)
    g = load_grasps(BOX_GRASPS[hand])
    k = np.arange(trials) % n_objects
    T = np.repeat(g.T_table_wrist[:1], trials, 0)
    T[:, :3, 3] += offsets[k]
    grasps = GraspSet(g.hand, g.joint_names, T, np.repeat(g.q[:1], trials, 0), None, [f"box{i}" for i in k])
    t0 = time.perf_counter()
    ev = Evaluator(scene, hand, cfg)
    build_s = time.perf_counter() - t0
    ev.evaluate(grasps.subset([0]))  # warm-up (thread-local data, torch)
    t0 = time.perf_counter()
    res = ev.evaluate(grasps)
    wall = time.perf_counter() - t0
    simulated = sum(r.reason != "pregrasp_collision" for r in res.records)
    out = {
        "benchmark": "evaluator",
        "config": {
            "hand": hand,
            "num_objects": n_objects,
            "ring_radius_m": c.ring_radius_m,
            "trials": trials,
            "mode": cfg.mode,
            "workers": cfg.n_workers or device_info()["cpu_count"],
            "timestep_s": cfg.timestep,
            "control_steps": cfg.steps_cover + cfg.steps_close + cfg.steps_squeeze + cfg.steps_lift,
        },
        "device": device_info(),
        "build_s": build_s,
        "wall_s": wall,
        "s_per_trial": wall / trials,
        "trials_per_hour": 3600 * trials / wall,
        "fully_simulated_fraction": simulated / trials,
        "success_rate": res.success_rate,
        "us_per_physics_step": _us_per_step(ev, grasps),
    }
    if c.verdicts is not None:
        out.update(verdict_agreement(c.verdicts, cfg))
    out["bars"] = eval_bars(out)
    return out


EVAL_BARS = {"trials_per_hour_min": 30_000, "verdict_agreement_min": 0.99}
"""The judge's speed and stability bars: >= 30,000 trials per hour on 2 cores with the grasp-pose checks on, and
>= 99 % of a dataset's stored grasps still succeeding (``--verdicts``)."""


def eval_bars(r: dict) -> dict:
    """:data:`EVAL_BARS` beside the benchmark's values (``met`` None where not measured)."""
    out = {}
    for key, bar in (("trials_per_hour", "trials_per_hour_min"), ("verdict_agreement", "verdict_agreement_min")):
        v = r.get(key)
        out[key] = {"value": v, "bar": EVAL_BARS[bar], "met": None if v is None else bool(v >= EVAL_BARS[bar])}
    return out


def _us_per_step(ev: Evaluator, grasps: GraspSet, steps: int = 2000) -> float:
    """Microseconds per ``mj_step`` of the benchmark's world with the hand at the first grasp's pre-grasp."""
    import mujoco

    from cadgrasp.sim_eval import compute_waypoints

    wp = compute_waypoints(ev.hand_model, grasps.T_table_wrist[:1], grasps.q[:1], ev.config)
    d = mujoco.MjData(ev.world.model)
    ev._reset(d, wp.T_pre[0], wp.q_pre[0])
    mujoco.mj_forward(ev.world.model, d)
    t0 = time.perf_counter()
    mujoco.mj_step(ev.world.model, d, steps)
    return 1e6 * (time.perf_counter() - t0) / steps


def verdict_agreement(root: str, cfg: EvalConfig) -> dict:
    """Every stored grasp of the dataset folder ``root`` judged again under ``cfg``: how many still succeed."""
    from pathlib import Path

    from cadgrasp.data.layout import DatasetLayout

    layout = DatasetLayout(Path(root))
    if not layout.root.is_dir():
        raise InputError(f"--verdicts {root}: no such dataset folder; pass one with stored grasps, e.g. data/test")
    n = ok = 0
    t0 = time.perf_counter()
    for name, g in layout.stored_grasps():
        recs = Evaluator(load_scene(layout.scene(name)), g.hand, cfg).evaluate(g).records
        n += len(recs)
        ok += sum(r.success for r in recs)
    return {
        "verdicts": str(root),
        "verdicts_judged": n,
        "verdict_agreement": ok / n if n else None,
        "verdicts_wall_s": time.perf_counter() - t0,
    }
