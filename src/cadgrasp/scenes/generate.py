"""Cluttered-scene generation: drop objects onto the table and let MuJoCo settle them.

Densities follow the paper: **dense** 8-11 objects; **random** 1-10 objects, made by deleting
objects from a dense scene and settling again; **loose** 1-2 objects. Objects are dropped at
random positions in a square workspace centred on the table-frame origin, with uniformly random
orientations, from staggered heights (so they start apart), and simulated with gravity until every
object is at rest. A drop that is unstable, does not come to rest or loses objects off the
workspace is retried with fresh random draws (``max_attempts``). All randomness comes from the seed,
and MuJoCo is deterministic, so the same seed gives the same scene.
"""

from dataclasses import asdict, dataclass

import mujoco
import numpy as np

from cadgrasp.configs import check_fields
from cadgrasp.errors import CadGraspError, ConfigError, SimulationError
from cadgrasp.geometry.sampling import random_quat
from cadgrasp.objects.base import ObjectSet
from cadgrasp.scenes.mjcf_scene import add_objects, add_table, object_bodies, set_object_masses
from cadgrasp.structures import PrimitiveAsset, Scene, SceneObject

DENSITIES = {"dense": (8, 11), "random": (1, 10), "loose": (1, 2)}
GENERATOR_VERSION = 1


@dataclass(frozen=True)
class SceneGenConfig:
    workspace_half_m: float = 0.12
    """Objects are dropped with their centres in [-w, w]^2 [m]."""
    keep_radius_m: float = 0.35
    """A settled object farther than this from the centre (in xy) counts as lost [m]."""
    drop_gap_m: float = 0.01
    """Vertical gap between the bounding spheres of stacked dropped objects [m]."""
    damping: float = 0.01
    """Free-joint damping while settling [N s/m, N m s/rad]: without it, round objects roll for ever."""
    timestep: float = 0.002
    settle_max_s: float = 5.0
    rest_linear_mps: float = 0.005
    rest_angular_rps: float = 0.05
    rest_hold_s: float = 0.2
    """All objects must stay below both speeds this long [s]."""
    max_attempts: int = 8
    object_mass: float = 0.1

    def __post_init__(self) -> None:
        check_fields(self, "> 0", "workspace_half_m", "timestep", "settle_max_s")
        check_fields(self, ">= 0", "drop_gap_m")
        check_fields(self, ">= 0", "damping", "rest_linear_mps", "rest_angular_rps", "rest_hold_s")
        check_fields(self, "int >= 1", "max_attempts")
        check_fields(self, "> 0", "object_mass", unit="[kg]")
        if self.keep_radius_m <= self.workspace_half_m:
            raise ConfigError(
                "SceneGenConfig",
                "keep_radius_m",
                self.keep_radius_m,
                f"must exceed workspace_half_m = {self.workspace_half_m} [m]",
            )


def bounding_radius(obj: SceneObject) -> float:
    from cadgrasp.objects.parts import mesh_parts

    if isinstance(obj.asset, PrimitiveAsset):
        s = np.asarray(obj.asset.size)
        r = {"box": np.linalg.norm(s), "ellipsoid": s.max(), "sphere": s[0]}.get(obj.asset.kind, s[0] + s[-1])
        return float(r) * obj.scale
    V = np.concatenate([v for v, _ in mesh_parts(obj.asset)]) * obj.scale
    return float(np.linalg.norm(V - V.mean(0), axis=1).max())


def settle(scene: Scene, cfg: SceneGenConfig) -> tuple[Scene, float] | None:
    """Simulate until every object is at rest; the settled scene and the simulated time, or None."""
    mjs = mujoco.MjSpec()
    mjs.option.timestep = cfg.timestep
    mjs.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    mjs.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    solref = [0.005, 1.0]
    add_table(mjs, scene, 1, 1, solref)
    add_objects(mjs, scene, 1, 1, solref)
    try:
        m = mjs.compile()
    except Exception as exc:
        raise SimulationError(f"cannot compile scene {scene.name!r} for settling: {exc}") from exc
    bodies = object_bodies(m, scene)
    set_object_masses(m, bodies, np.array([o.mass for o in scene.objects]))
    m.dof_damping[:] = cfg.damping
    d = mujoco.MjData(m)
    dof = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in bodies])
    chunk = max(1, int(round(0.02 / cfg.timestep)))  # check rest every 20 ms
    need = int(np.ceil(cfg.rest_hold_s / (chunk * cfg.timestep)))
    calm = 0
    while d.time < cfg.settle_max_s:
        mujoco.mj_step(m, d, chunk)
        if any(d.warning[w].number for w in (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS)):
            return None
        lin = np.linalg.norm(d.qvel[dof[:, None] + np.arange(3)], axis=-1)
        ang = np.linalg.norm(d.qvel[dof[:, None] + np.arange(3, 6)], axis=-1)
        calm = calm + 1 if (lin.max() < cfg.rest_linear_mps and ang.max() < cfg.rest_angular_rps) else 0
        if calm >= need:
            break
    else:
        return None
    objects = []
    for o, b in zip(scene.objects, bodies):
        adr = m.jnt_qposadr[m.body_jntadr[b]]
        q = d.qpos[adr + 3 : adr + 7] / np.linalg.norm(d.qpos[adr + 3 : adr + 7])
        objects.append(SceneObject(o.name, o.asset, d.qpos[adr : adr + 3].copy(), q, o.scale, o.mass, o.friction))
    return Scene(objects, scene.table_friction, scene.name, dict(scene.meta)), float(d.time)


def _drop(object_set: ObjectSet, ids: list[str], rng: np.random.Generator, cfg: SceneGenConfig, name: str) -> Scene:
    """Initial poses: random xy and orientation; each object starts just above every earlier object
    whose bounding sphere it overlaps in xy, so nothing starts interpenetrating and drops stay short."""
    objs, placed = [], []  # placed: (xy, z, r)
    for oid in ids:
        o = SceneObject(
            f"{object_set.name}_{oid}",
            object_set.asset(oid),
            np.zeros(3),
            random_quat(rng),
            mass=object_set.mass_kg(oid) or cfg.object_mass,
        )
        r = bounding_radius(o)
        xy = rng.uniform(-cfg.workspace_half_m, cfg.workspace_half_m, 2)
        z = r + 0.005
        for xy_j, z_j, r_j in placed:
            if np.linalg.norm(xy - xy_j) < r + r_j:
                z = max(z, z_j + r_j + r + cfg.drop_gap_m)
        o.position = np.array([xy[0], xy[1], z])
        placed.append((xy, z, r))
        objs.append(o)
    return Scene(objs, name=name)


def _settled_ok(result, cfg: SceneGenConfig) -> bool:
    if result is None:
        return False
    scene, _ = result
    return all(np.linalg.norm(o.position[:2]) <= cfg.keep_radius_m for o in scene.objects)


def generate_scene(
    object_set: ObjectSet,
    density: str,
    seed: int,
    split: str = "train",
    name: str | None = None,
    config: SceneGenConfig | None = None,
) -> Scene:
    """One settled scene of the given density from the object set's split, deterministic in ``seed``."""
    cfg = config or SceneGenConfig()
    if density not in DENSITIES:
        raise CadGraspError(f"unknown density {density!r}; use one of {list(DENSITIES)}")
    pool = object_set.ids(split)
    rng = np.random.default_rng(seed)
    lo, hi = DENSITIES["dense" if density == "random" else density]
    if len(pool) < lo:
        raise CadGraspError(
            f"object set {object_set.name!r} ({split}) has {len(pool)} objects; a {density} scene needs at least {lo}"
        )
    hi = min(hi, len(pool))  # a set smaller than the density's largest count fills its scenes with what it has
    name = name or f"{density}_{seed}"
    for attempt in range(cfg.max_attempts):
        n = int(rng.integers(lo, hi + 1))
        ids = sorted(rng.choice(pool, size=n, replace=False).tolist())
        dropped = _drop(object_set, ids, rng, cfg, name)
        id_of = {o.name: oid for o, oid in zip(dropped.objects, ids)}
        result = settle(dropped, cfg)
        if not _settled_ok(result, cfg):
            continue
        scene, t = result
        if density == "random":  # delete objects from the dense scene, then settle what is left
            keep = int(rng.integers(1, min(DENSITIES["random"][1], n) + 1))
            idx = sorted(rng.choice(n, size=keep, replace=False).tolist())
            scene = Scene([scene.objects[i] for i in idx], name=name)
            result = settle(scene, cfg)
            if not _settled_ok(result, cfg):
                continue
            scene, t2 = result
            t += t2
        scene.meta = {
            "generator": {"version": GENERATOR_VERSION, "config": asdict(cfg)},
            "density": density,
            "seed": int(seed),
            "object_set": object_set.name,
            "split": split,
            "object_ids": [id_of[o.name] for o in scene.objects],
            "attempts": attempt + 1,
            "settle_time_s": t,
        }
        return scene
    raise SimulationError(
        f"could not settle a {density} scene with seed {seed} in {cfg.max_attempts} attempts "
        "(unstable or objects rolled off); try another seed or a larger keep_radius_m"
    )
