"""Keep only grasp candidates that touch, that the simulator confirms, and that survive wrist jitter.

Per candidate, in order (the first failing test names the rejection, one of ``REJECTIONS``):
1. ``contact_penetration``: an active finger's distal link is more than ``contact_penetration_max_m``
   inside the target; ``contact_gap``: one is farther than ``contact_gap_max_m`` from it (exact MuJoCo
   distances, ``contact.py``). A stored grasp must touch, so its IBS has contacts;
2. ``penetration``: the hand at the grasp pose penetrates the scene by ``penetration_max_m`` or more
   (exact MuJoCo geom distances, joints clamped);
3. the foundation evaluator in protocol mode (its reasons: ``pregrasp_collision``, ``unstable``,
   ``not_lifted``, ``dropped``);
4. ``pregrasp_clearance``: the pre-grasp clears the scene by ``pregrasp_clearance_min_m`` or less;
5. ``strict``: the evaluator in strict mode (objects collide, the target must be lifted, and held where
   the evaluator reports ``held``) fails; only with ``require_strict`` (its verdict is recorded anyway);
6. ``not_robust``: fewer than ``robustness.k`` of ``robustness.n`` perturbed copies (wrist moved up to
   ``translation_m`` and turned up to ``rotation_deg``) succeed in strict mode (and are held); only with
   ``robustness.require`` (the counts are recorded for every grasp that reached the test).

:meth:`GraspValidator.validate_first` validates in chunks, in candidate order, and stops once enough are kept:
the candidates after that point are ``SKIPPED`` (not tested). Each candidate's verdict depends on it alone (its
perturbation stream is named by its index), so the first ``need`` kept ones are those :meth:`validate` keeps.
"""

from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from cadgrasp.errors import ConfigError
from cadgrasp.seeds import rng as seeded_rng
from cadgrasp.sim_eval import EvalConfig, Evaluator, legacy_rules
from cadgrasp.structures import GraspSet, Scene
from cadgrasp.synthesis.contact import ContactModel

REJECTIONS = (
    "contact_penetration",
    "contact_gap",
    "penetration",
    "pregrasp_collision",
    "unstable",
    "not_lifted",
    "dropped",
    "pregrasp_clearance",
    "strict",
    "not_robust",
)
SKIPPED = "skipped"
"""The reason of a candidate :meth:`GraspValidator.validate_first` did not test (enough were kept before it)."""


@dataclass(frozen=True)
class RobustnessConfig:
    n: int = 4
    """Perturbed copies per grasp, each evaluated in protocol and strict mode."""
    k: int = 3
    """A grasp is ``robust`` when at least this many copies succeed in strict mode (target lifted, and
    held where the evaluator reports it)."""
    translation_m: float = 0.002
    """Wrist offsets are uniform in the ball of this radius, in the table frame [m]."""
    rotation_deg: float = 2.0
    """Wrist rotations about a uniform axis through the wrist origin by an angle uniform in
    [-rotation_deg, rotation_deg] [deg]."""
    require: bool = True
    """Reject grasps that are not robust (``not_robust``); False records the counts only."""

    def __post_init__(self) -> None:
        if self.n < 0 or self.k < 0 or self.k > self.n:
            raise ConfigError("RobustnessConfig", "k", (self.n, self.k), "need integers 0 <= k <= n")
        for k in ("translation_m", "rotation_deg"):
            if not np.isfinite(getattr(self, k)) or getattr(self, k) < 0:
                raise ConfigError("RobustnessConfig", k, getattr(self, k), "must be finite and >= 0")


@dataclass(frozen=True)
class ValidationConfig:
    penetration_max_m: float = 0.002
    """Deepest allowed hand-scene penetration at the grasp pose [m] (DexGraspNet 2.0's 2 mm)."""
    contact_gap_max_m: float = 0.002
    """Every active finger's distal link must be at most this far from the target [m]."""
    contact_penetration_max_m: float = 0.002
    """... and at most this deep inside it [m]."""
    pregrasp_clearance_min_m: float = 0.0025
    """The pre-grasp must clear the scene by more than this [m] (DexGraspNet 2.0)."""
    require_strict: bool = True
    """Reject grasps that fail in strict mode (``strict``): a stored grasp for X lifts (and holds) X."""
    robustness: RobustnessConfig = field(default_factory=RobustnessConfig)
    protocol: EvalConfig = legacy_rules(EvalConfig(mode="protocol", wrist_stiffness_n_m=None))
    """The protocol-mode simulation. Its wrist is the stiff one (``wrist_stiffness_n_m`` None) that validated
    every stored dataset grasp before the evaluator's PD-driven wrist: harsher at the start of the lift,
    so a kept grasp also holds with the gentler default (re-evaluated: docs/data.md), and the settings hash of the
    datasets made before stays the same (``legacy_rules`` too: protocol mode applies no grasp-pose rule, and the
    fields at their legacy values keep the hash)."""
    strict: EvalConfig = EvalConfig(mode="strict", wrist_stiffness_n_m=None)
    """The strict-mode simulation (the same wrist) under the judge's rules: a grasp penetrating the scene by more
    than 2 mm or itself by more than 1 mm at the grasp pose fails (``grasp_penetration``, ``self_collision``), and
    fingers collide with each other. Folders validated before those rules (``sim_eval.legacy_rules``) read back
    with them; ``cadgrasp data repair`` brings one under today's."""

    def __post_init__(self) -> None:
        for k in ("penetration_max_m", "contact_gap_max_m", "contact_penetration_max_m", "pregrasp_clearance_min_m"):
            if not np.isfinite(getattr(self, k)) or getattr(self, k) < 0:
                raise ConfigError("ValidationConfig", k, getattr(self, k), "must be finite and >= 0 [m]")

    def to_dict(self) -> dict:
        return asdict(self)

    def with_eval_workers(self, workers: int | None) -> "ValidationConfig":
        """These filters with both simulations on ``workers`` threads (None: as they are; verdicts do not
        depend on it)."""
        if workers is None:
            return self
        return replace(
            self, protocol=replace(self.protocol, n_workers=workers), strict=replace(self.strict, n_workers=workers)
        )


@dataclass
class Validation:
    keep: np.ndarray
    """(N,) bool: passed every test."""
    reason: list[str | None]
    """Per candidate, None when kept, else one of REJECTIONS."""
    contact_gap_m: np.ndarray
    """(N, F) signed distance of each active finger's distal link to the target, nan for inactive
    fingers (negative = penetration) [m]."""
    penetration_m: np.ndarray
    """(N,) depth of the deepest hand-scene penetration at the grasp pose (0 when apart) [m]."""
    pregrasp_clearance_m: np.ndarray
    """(N,) hand-scene distance at the pre-grasp, capped at 1 cm (nan when not simulated) [m]."""
    lift_height_m: np.ndarray
    """(N,) rise of the target object in protocol mode (nan when not simulated) [m]."""
    strict_success: np.ndarray
    """(N,) bool strict-mode verdict (False when not simulated in strict mode)."""
    strict_reason: list[str]
    """Per candidate, the strict-mode failure reason ("" on success or when not simulated)."""
    strict_held: np.ndarray
    """(N,) bool: the strict evaluation ended with the target held (the evaluator's ``held``)."""
    strict_target_lifted: np.ndarray
    """(N,) bool: the strict evaluation lifted the target (the evaluator's ``target_lifted``)."""
    perturb_success_protocol: np.ndarray
    """(N,) int perturbed copies that succeed in protocol mode (-1 when not tested)."""
    perturb_success_strict: np.ndarray
    """(N,) int perturbed copies that succeed in strict mode and are held (-1 when not tested)."""
    robust: np.ndarray
    """(N,) bool: at least ``robustness.k`` strict successes among the perturbed copies."""
    simulated: int
    """Candidates that reached the protocol simulation."""


def _skipped(n: int, n_fingers: int) -> Validation:
    """A :class:`Validation` of n untested candidates (reason ``SKIPPED``)."""
    nan, no, minus = np.full(n, np.nan), np.zeros(n, bool), np.full(n, -1)
    return Validation(
        no, [SKIPPED] * n, np.full((n, n_fingers), np.nan), nan, nan, nan, no, [""] * n, no, no, minus, minus, no, 0
    )


def _concat_validations(parts: list[Validation]) -> Validation:
    """The candidates of ``parts`` in order, as one :class:`Validation`."""
    lists = ("reason", "strict_reason")
    kw = {}
    for f in fields(Validation):
        vals = [getattr(p, f.name) for p in parts]
        if f.name == "simulated":
            kw[f.name] = int(sum(vals))
        elif f.name in lists:
            kw[f.name] = [x for v in vals for x in v]
        else:
            kw[f.name] = np.concatenate(vals)
    return Validation(**kw)


def perturb_wrists(T_table_wrist: np.ndarray, n: int, rng: np.random.Generator, cfg: RobustnessConfig) -> np.ndarray:
    """n perturbed copies (n, 4, 4) of one wrist pose T_table_wrist (4, 4): offset uniform in the ball of
    radius ``translation_m`` (table frame), rotated about a uniform axis through the wrist origin by an
    angle uniform in +-``rotation_deg``."""
    T = np.repeat(np.asarray(T_table_wrist, float)[None], n, 0)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    offset = u * (cfg.translation_m * rng.uniform(0, 1, n) ** (1 / 3))[:, None]
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = np.radians(cfg.rotation_deg) * rng.uniform(-1, 1, n)
    K = np.zeros((n, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K -= K.transpose(0, 2, 1)
    s, c = np.sin(ang)[:, None, None], np.cos(ang)[:, None, None]
    R = np.eye(3) + s * K + (1 - c) * K @ K  # Rodrigues
    T[:, :3, :3] = R @ T[:, :3, :3]
    T[:, :3, 3] += offset
    return T


def _held(rec) -> bool:
    """Strict success with the target held (strict mode requires both; checked again so a config that
    relaxes the evaluator's rule cannot keep a grasp that is not held)."""
    return bool(rec.success) and bool(rec.held)


class GraspValidator:
    """Validates candidates of one hand in one scene; reuse it for the scene's batches."""

    def __init__(self, scene: Scene, hand: str, config: ValidationConfig | None = None) -> None:
        self.cfg = config or ValidationConfig()
        self.scene = scene
        self.protocol = Evaluator(scene, hand, self.cfg.protocol)
        self.strict = Evaluator(scene, hand, self.cfg.strict)
        self.contact = ContactModel(scene, hand)

    def perturbations(self, grasps: GraspSet, i: int, seed: int, round: int) -> np.ndarray:
        """The perturbed wrists (n, 4, 4) of grasp i: stream (seed, scene, target, "perturb", round,
        candidate), with round and candidate from the grasps' extras when they have them."""
        ex = grasps.extras or {}
        rnd = int(ex["round"][i]) if "round" in ex else round
        cand = int(ex["candidate"][i]) if "candidate" in ex else i
        r = seeded_rng(seed, self.scene.name, grasps.target[i], "perturb", rnd, cand)
        return perturb_wrists(grasps.T_table_wrist[i], self.cfg.robustness.n, r, self.cfg.robustness)

    def validate_first(
        self,
        grasps: GraspSet,
        need: int,
        fingers: np.ndarray | None = None,
        seed: int = 0,
        round: int = 0,
        chunk: int = 16,
    ) -> Validation:
        """:meth:`validate` on chunks of ``chunk`` candidates in order, stopping once ``need`` are kept; the rest
        are ``SKIPPED``. ``np.flatnonzero(keep)[:need]`` is what it is for :meth:`validate` (each verdict depends
        on its candidate alone), at the cost of simulating only up to the chunk that fills ``need``."""
        n = len(grasps)
        if chunk < 1:
            raise ConfigError("GraspValidator", "chunk", chunk, "must be an integer >= 1")
        active = self.contact.active(grasps, fingers)
        named = grasps.subset(np.arange(n))  # a copy whose extras name every candidate's index and round
        named.extras.setdefault("candidate", np.arange(n))
        named.extras.setdefault("round", np.full(n, round))
        parts, kept, start = [], 0, 0
        while start < n and kept < need:
            idx = np.arange(start, min(n, start + chunk))
            parts.append(self.validate(named.subset(idx), active[idx], seed, round))
            kept += int(parts[-1].keep.sum())
            start = int(idx[-1]) + 1
        parts.append(_skipped(n - start, int(active.shape[1])))  # empty when every candidate was tested
        return _concat_validations(parts)

    def validate(
        self, grasps: GraspSet, fingers: np.ndarray | None = None, seed: int = 0, round: int = 0
    ) -> Validation:
        """Validate N candidates. ``fingers`` (N, F) bool: the active contacts (None: the grasps'
        ``extras['fingers']``, else every finger); ``seed`` and ``round`` name the perturbation streams."""
        n, cfg = len(grasps), self.cfg
        gap = self.contact.gaps(grasps, fingers)
        reason: list[str | None] = [None] * n
        for i in range(n):
            if np.nanmin(gap[i], initial=np.inf) < -cfg.contact_penetration_max_m:
                reason[i] = "contact_penetration"
            elif np.nanmax(gap[i], initial=-np.inf) > cfg.contact_gap_max_m:
                reason[i] = "contact_gap"
        pen = np.array([max(0.0, -self.protocol.clearance(grasps.T_table_wrist[i], grasps.q[i])) for i in range(n)])
        for i in range(n):
            if reason[i] is None and pen[i] >= cfg.penetration_max_m:
                reason[i] = "penetration"
        pre, lift = np.full(n, np.nan), np.full(n, np.nan)
        todo = [i for i in range(n) if reason[i] is None]
        if todo:
            res = self.protocol.evaluate(grasps.subset(todo))
            for i, rec in zip(todo, res.records):
                pre[i] = rec.pregrasp_clearance_m
                lift[i] = rec.lift_height_m.get(rec.target, np.nan) if rec.target else np.nan
                if not rec.success:
                    reason[i] = rec.reason
                elif rec.pregrasp_clearance_m <= cfg.pregrasp_clearance_min_m:
                    reason[i] = "pregrasp_clearance"
        strict_ok, strict_reason = np.zeros(n, bool), [""] * n
        strict_held, strict_lifted = np.zeros(n, bool), np.zeros(n, bool)
        passed = [i for i in range(n) if reason[i] is None]
        if passed:
            for i, rec in zip(passed, self.strict.evaluate(grasps.subset(passed)).records):
                strict_held[i], strict_lifted[i] = bool(rec.held), bool(rec.target_lifted)
                strict_ok[i] = _held(rec)
                strict_reason[i] = "" if strict_ok[i] else (rec.reason or "not_held")
                if cfg.require_strict and not strict_ok[i]:
                    reason[i] = "strict"
        n_p, n_s = np.full(n, -1), np.full(n, -1)
        robust = np.zeros(n, bool)
        rc = cfg.robustness
        tested = [i for i in range(n) if reason[i] is None]
        if tested and rc.n == 0:
            n_p[tested] = n_s[tested] = 0
        elif tested:
            Ts = np.concatenate([self.perturbations(grasps, i, seed, round) for i in tested])
            rep = np.repeat(tested, rc.n)
            copies = grasps.subset(rep)
            copies.T_table_wrist = Ts
            p = np.array([r.success for r in self.protocol.evaluate(copies).records]).reshape(-1, rc.n)
            s = np.array([_held(r) for r in self.strict.evaluate(copies).records]).reshape(-1, rc.n)
            n_p[tested], n_s[tested] = p.sum(1), s.sum(1)
        robust = n_s >= rc.k
        if rc.require:
            for i in tested:
                if not robust[i]:
                    reason[i] = "not_robust"
        keep = np.array([r is None for r in reason], dtype=bool)
        return Validation(
            keep,
            reason,
            gap,
            pen,
            pre,
            lift,
            strict_ok,
            strict_reason,
            strict_held,
            strict_lifted,
            n_p,
            n_s,
            robust,
            len(todo),
        )
