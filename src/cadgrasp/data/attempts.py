"""The grasp critic's data: every stage-2 particle of a scene's IBS, simulated in both modes.

``make_attempts(DIR)`` (``cadgrasp data attempts DIR``) writes, per scene with stored grasps,
``attempts/<scene>.npz``: for up to ``AttemptsConfig.grasps_per_scene`` of its grasps (evenly spaced), the
ground-truth IBS (``OracleStage1``) read against each IBS source (``observed``: the oracle's single view;
``complete``: the complete scene), stage 2's k particles of each, and for every particle its verdict in protocol
and strict mode, the judge's grasp-pose penetration and self-penetration, and stage 2's final energy terms. What a
camera saw is stored beside them: per IBS, up to ``cloud_points`` points of the observed cloud within
``cloud_radius_m`` of its grasp point (table frame), and the camera centre, so the critic trains on what it will see
at inference (never the complete scene). The ``learned`` source (not a default) adds the IBS the learned stage 1
proposes from the same view (their targets inferred by the judge: the object nearest the palm). The job runner
(:mod:`cadgrasp.data.jobs`) makes it resumable: a scene is redone when its scene or grasp file changed, and a folder
made with other settings is refused.
"""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cadgrasp.configs import check_fields
from cadgrasp.critic.features import near_indices
from cadgrasp.data.executor import Executor
from cadgrasp.data.jobs import JobRunner, Progress, file_sha256
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import CadGraspError, ConfigError
from cadgrasp.formats.attempts import save_attempts
from cadgrasp.formats.grasps import load_grasps
from cadgrasp.formats.scene import load_scene
from cadgrasp.geometry.sampling import evenly_spaced_indices
from cadgrasp.ibs.ranking import FCConfig
from cadgrasp.pipeline import GraspPipeline, PipelineConfig
from cadgrasp.seeds import derive_seed
from cadgrasp.sim_eval import EvalConfig, Evaluator
from cadgrasp.stage1.oracle import OracleStage1, OracleViewConfig, oracle_view
from cadgrasp.stage2.inputs import InputConfig, prepare_inputs
from cadgrasp.stage2.optimizer import OptimizerConfig

JOB = "attempts"
JOB_VERSION = 1
SOURCES = ("observed", "complete", "learned")
"""IBS sources of attempts: the ground-truth IBS read against the oracle's view (``observed``) or the complete scene
(``complete``), or the IBS the learned stage 1 proposes from the oracle's view (``learned``: its first round, wrist
pose by wrist pose, read against the view as at inference)."""
DEFAULT_SOURCES = ("observed", "complete")


@dataclass(frozen=True)
class AttemptsConfig:
    """What ``make_attempts`` runs per scene."""

    hand: str = "leap"
    """The hand stage 2 optimizes and the judge simulates."""
    grasps_per_scene: int = 8
    """Stored grasps used per scene (evenly spaced in the file): their ground-truth IBS are the attempts' IBS."""
    sources: tuple[str, ...] = DEFAULT_SOURCES
    """IBS sources (:data:`SOURCES`), each a separate set of attempts."""
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    """Stage 2 (its defaults). Every IBS is optimized, valid or not: the critic also sees the hard ones."""
    inputs: InputConfig = field(default_factory=InputConfig)
    """Stage 2's IBS-point draws."""
    force_closure: FCConfig = field(default_factory=FCConfig)
    """The IBS ranking (its kept contacts are stage 2's inputs)."""
    view: OracleViewConfig = field(default_factory=OracleViewConfig)
    """The single view the observed source and the stored cloud come from."""
    cloud_radius_m: float = 0.2
    """Observed points kept per IBS: within this distance of its grasp point [m]."""
    cloud_points: int = 1024
    """At most this many of them (a seeded random subset)."""
    seed: int = 0

    def __post_init__(self) -> None:
        check_fields(self, "int >= 1", "grasps_per_scene")
        check_fields(self, "> 0", "cloud_radius_m", unit="[m]")
        if not isinstance(self.cloud_points, int) or self.cloud_points < 16:
            raise ConfigError("AttemptsConfig", "cloud_points", self.cloud_points, "must be an integer >= 16")
        bad = [s for s in self.sources if s not in SOURCES]
        if bad or not self.sources:
            raise ConfigError("AttemptsConfig", "sources", self.sources, f"use a non-empty subset of {SOURCES}")

    def pipeline(self) -> PipelineConfig:
        """The pipeline the attempts run: this stage 2 and IBS ranking, every candidate optimized."""
        return PipelineConfig(optimizer=self.optimizer, inputs=self.inputs, force_closure=self.force_closure,
                              skip_invalid=False)  # fmt: skip


@dataclass(frozen=True)
class AttemptsWork:
    """One scene's attempts file: ``work(name) -> ([file], stats)`` (picklable, any executor)."""

    root: Path
    config: AttemptsConfig

    def __call__(self, name: str) -> tuple[list[Path], dict]:
        cfg, layout = self.config, DatasetLayout(self.root)
        scene = load_scene(layout.scene(name))
        gf = layout.find_grasps(name)
        grasps = load_grasps(gf)
        if not len(grasps):  # a scene synthesis found no grasp for: nothing to attempt
            return [], {"ibs": 0, "attempts": 0, "strict": 0, "protocol": 0}
        pick = evenly_spaced_indices(len(grasps), cfg.grasps_per_scene)
        grasps = grasps.subset(pick)
        stage1 = OracleStage1(scene, grasps, "complete")
        view = oracle_view(scene, sorted({ibs.target for ibs in stage1.labels}), cfg.view)
        obs = view.observation
        pipe = GraspPipeline(cfg.hand, None, cfg.pipeline())
        k = cfg.optimizer.particles
        rng = np.random.default_rng(derive_seed(cfg.seed, "attempts", name))
        clouds = [_near(obs.points_table, ibs.T_table_ibs[:3, 3], cfg, rng) for ibs in stage1.labels]
        judges = {
            "protocol": Evaluator(scene, cfg.hand, EvalConfig()),
            "strict": Evaluator(scene, cfg.hand, EvalConfig(mode="strict")),
        }
        cols: dict[str, list] = {
            c: []
            for c in (
                "source", "ibs", "particle", "T_table_wrist", "q", "protocol", "strict", "reason_protocol",
                "reason_strict", "grasp_penetration_m", "self_penetration_m", "energy", "fc_score", "valid",
            )
        }  # fmt: skip
        terms: dict[str, list] = {}
        ibs_frames = [ibs.T_table_ibs for ibs in stage1.labels]
        for source in cfg.sources:
            first = 0  # the stored cloud of candidate i of this source is clouds[first + i]
            if source == "learned":
                cands = _learned_stage1(cfg.seed, name).propose(obs)
                first = len(clouds)
                for c in cands:
                    clouds.append(_near(obs.points_table, c.ibs.T_table_ibs[:3, 3], cfg, rng))
                    ibs_frames.append(c.ibs.T_table_ibs)
                if not cands:
                    continue
            else:
                cands = stage1.candidates(source, obs if source == "observed" else None)
            cands = pipe.rank(cands)
            inp = prepare_inputs(cands, cfg.inputs, "cpu", observed=False)
            res = pipe.optimizer.optimize(inp, [c.ibs.target for c in cands])
            for i, c in enumerate(cands):
                g = res.particles.subset(list(range(i * k, i * k + k)))
                recs = {m: ev.evaluate(g).records for m, ev in judges.items()}
                for j in range(k):
                    cols["source"].append(source)
                    cols["ibs"].append(first + i)
                    cols["particle"].append(j)
                    cols["T_table_wrist"].append(g.T_table_wrist[j])
                    cols["q"].append(g.q[j])
                    for m in judges:
                        r = recs[m][j]
                        cols[m].append(bool(r.success))
                        cols[f"reason_{m}"].append("" if r.success else (r.reason or "failed"))
                    r = recs["protocol"][j]
                    cols["grasp_penetration_m"].append(r.grasp_penetration_m)
                    cols["self_penetration_m"].append(r.self_penetration_m)
                    cols["energy"].append(float(res.all_energy[i, j]))
                    cols["fc_score"].append(float(c.fc_score))
                    cols["valid"].append(bool(c.valid))
                    for t, v in res.all_terms.items():
                        terms.setdefault(t, []).append(float(v[i, j]))
        arrays = {n: np.asarray(v) for n, v in cols.items()}
        arrays["source"] = arrays["source"].astype("U8")
        for n in ("reason_protocol", "reason_strict"):
            arrays[n] = arrays[n].astype("U24")
        for t, v in terms.items():
            arrays[f"term_{t}"] = np.asarray(v)
        arrays["cloud_table"] = np.stack([c[0] for c in clouds]).astype(np.float32)
        arrays["cloud_count"] = np.asarray([c[1] for c in clouds], np.int64)
        arrays["T_table_ibs"] = np.stack(ibs_frames)
        arrays["grasp_index"] = pick
        arrays["camera_table"] = np.asarray(obs.camera_centre_table, np.float64)
        arrays["view_try"] = np.asarray(view.try_index)
        arrays["target"] = np.asarray([ibs.target for ibs in stage1.labels]).astype("U64")
        out = layout.attempts(name)
        meta = {"scene": name, "hand": cfg.hand, "grasps_sha256": file_sha256(gf)}
        save_attempts(out, arrays, meta)
        stats = {
            "ibs": len(pick),
            "attempts": int(len(arrays["strict"])),
            "strict": int(arrays["strict"].sum()),
            "protocol": int(arrays["protocol"].sum()),
        }
        return [out], stats


def _near(points: np.ndarray, centre: np.ndarray, cfg: AttemptsConfig, rng: np.random.Generator):
    """What the camera saw near a grasp point: (cloud_points, 3) float32 padded, and the count."""
    near = near_indices(points, centre, cfg.cloud_radius_m, cfg.cloud_points, rng)
    pts = np.zeros((cfg.cloud_points, 3), np.float32)
    pts[: len(near)] = points[near]
    return pts, len(near)


_LEARNED: dict = {}


def _learned_stage1(seed: int, scene: str):
    """The shipped learned stage 1, loaded once per process, seeded per scene."""
    from cadgrasp.stage1.learned import LearnedStage1

    if "base" not in _LEARNED:
        _LEARNED["base"] = LearnedStage1.from_pretrained()
    return _LEARNED["base"].reseeded(derive_seed(seed, "attempts-learned", scene))


def make_attempts(
    folder: str | Path,
    config: AttemptsConfig | None = None,
    scenes: list[str] | None = None,
    progress: Progress | None = None,
    overwrite: bool = False,
    executor: Executor | None = None,
) -> dict:
    """``attempts/<scene>.npz`` for every scene with stored grasps (or those of ``scenes``), resumably."""
    layout = DatasetLayout(Path(folder))
    cfg = config or AttemptsConfig()
    names = [s for s in (scenes or layout.scene_names()) if layout.find_grasps(s) is not None]
    if not names:
        raise CadGraspError(f"no scene in {layout.root} has stored grasps; synthesize them with `cadgrasp synth`")

    def inputs(scene: str) -> list[Path]:
        return [layout.scene(scene), layout.find_grasps(scene)]

    runner = JobRunner(layout, JOB, JOB_VERSION, cfg, names, inputs, overwrite=overwrite, progress=progress)
    runner.run(AttemptsWork(layout.root, cfg), executor)
    st = runner.stats()
    total = sum(v["attempts"] for v in st.values())
    return runner.finish(
        {
            "scenes": len(st),
            "ibs": sum(v["ibs"] for v in st.values()),
            "attempts": total,
            "strict_rate": sum(v["strict"] for v in st.values()) / total if total else None,
            "protocol_rate": sum(v["protocol"] for v in st.values()) / total if total else None,
        }
    )
