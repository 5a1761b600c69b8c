"""``CADGrasp``: one object from a single-view observation to ranked grasps of any hand.

``CADGrasp.from_pretrained()`` loads the three stage-1 models (the shipped default weights, or run folders
of ``cadgrasp train``), and ``CADGrasp(...)(observation)`` runs stage 1 (scene network, wrist-pose
diffusion, IBS diffusion) -> IBS ranking (force closure) -> stage 2 (the hand optimized against each kept
IBS), returning a :class:`~cadgrasp.predict.prediction.Prediction`. The IBS is hand-agnostic (its frame is
the grasp point and the palm rotation), so the LEAP-trained stage 1 drives any registered hand's stage 2
(``hand="allegro"``: zero-shot, as the paper's cross-embodiment rows).
"""

import dataclasses
import time
from pathlib import Path

import numpy as np

from cadgrasp.errors import InputError
from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.models.pretrained import default_weights_dir, read_model_config
from cadgrasp.pipeline import GraspPipeline
from cadgrasp.predict.config import PredictConfig
from cadgrasp.predict.prediction import Prediction, build_prediction
from cadgrasp.seeds import derive_seed
from cadgrasp.stage1.base import Stage1
from cadgrasp.structures import Observation
from cadgrasp.threads import torch_threads

WEIGHT_KINDS = {"scene": "scene_net", "wrist": "wrist_diffusion", "ibs": "ibs_diffusion"}
"""The three stage-1 models: the name ``from_pretrained`` takes them by -> the model kind."""

DEFAULT_WEIGHTS_NOTE = "default weights: briefly trained on the CPU on 6-51 scenes with grasps, weak (docs/stage1.md)"
"""What the shipped weights are, said wherever a result made with them is reported."""


def model_info(name: str, weights: str | Path) -> dict:
    """What the report says about one stage-1 model: its folder (``default`` for the shipped one), kind,
    sha256 of the weights (from its config.json), training steps and data, and whether it is the default."""
    kind = WEIGHT_KINDS[name]
    default = str(weights) == "default"
    folder = default_weights_dir(kind) if default else Path(weights)
    meta = read_model_config(folder)
    if meta["kind"] != kind:
        raise InputError(
            f"--{name}-weights {weights}: holds a {meta['kind']} model, not a {kind}; pass a {kind} folder "
            f"(`cadgrasp train {name} ... --out RUN`) or 'default'"
        )
    extra = meta.get("extra", {})
    return {
        "kind": kind,
        "path": "default" if default else str(folder),
        "default": default,
        "sha256": meta["sha256"],
        "dtype": meta.get("dtype"),
        "steps": extra.get("steps"),
        "preset": extra.get("preset"),
        "trained_on_scenes": len(extra.get("dataset_scenes") or []) or None,
        "cadgrasp_version": meta.get("cadgrasp_version"),
    }


def _weights_by_name(weights: str | Path | dict) -> dict[str, str | Path]:
    if isinstance(weights, (str, Path)):
        if str(weights) != "default":
            raise InputError(
                f"weights={weights!r}: pass 'default' (the shipped models) or a dict naming a folder (or "
                f"'default') per model: {{'scene': ..., 'wrist': ..., 'ibs': ...}}"
            )
        return dict.fromkeys(WEIGHT_KINDS, "default")
    if not isinstance(weights, dict):
        raise InputError(f"weights must be 'default' or a dict {{'scene', 'wrist', 'ibs'}} of folders, got {weights!r}")
    unknown = sorted(set(weights) - set(WEIGHT_KINDS))
    if unknown:
        raise InputError(f"weights: unknown model names {unknown}; use {sorted(WEIGHT_KINDS)}")
    return {k: weights.get(k, "default") for k in WEIGHT_KINDS}


class CADGrasp:
    """Stage 1 -> IBS ranking -> stage 2 on one observation (see the module docstring).

    Build it with :meth:`from_pretrained`; ``CADGrasp(stage1, config)`` takes any :class:`Stage1` (e.g.
    the oracle, for an upper bound)."""

    def __init__(self, stage1: Stage1, config: PredictConfig | None = None, models: dict[str, dict] | None = None):
        self.config = config or PredictConfig()
        self.stage1 = stage1
        self.models = dict(models or {})
        """Per stage-1 model (``scene``, ``wrist``, ``ibs``), :func:`model_info` of what was loaded."""
        self.pipeline = GraspPipeline(self.config.hand, stage1, self.config.pipeline)
        self._hand_model = HandModel(self.config.hand)

    @classmethod
    def from_pretrained(
        cls,
        weights: str | Path | dict = "default",
        hand: str | None = None,
        device: str | None = None,
        config: PredictConfig | None = None,
    ) -> "CADGrasp":
        """The learned pipeline with stage-1 models ``weights``: ``"default"`` (the shipped ones) or a dict
        ``{"scene": RUN|"default", "wrist": ..., "ibs": ...}`` (missing names: the default). ``hand``
        (default ``leap``) and ``device`` (default ``cpu``) override ``config``'s."""
        from cadgrasp.stage1.learned import LearnedStage1

        cfg = config or PredictConfig()
        over = {k: v for k, v in (("hand", hand), ("device", device)) if v is not None}
        if over:
            cfg = dataclasses.replace(cfg, **over)
        by_name = _weights_by_name(weights)
        models = {name: model_info(name, w) for name, w in by_name.items()}
        stage1 = LearnedStage1.from_pretrained(
            scene=str(by_name["scene"]), wrist=str(by_name["wrist"]), ibs=str(by_name["ibs"]), config=cfg.stage1
        )
        return cls(stage1, cfg, models)

    @property
    def hand(self) -> str:
        return self.config.hand

    @property
    def default_weights(self) -> bool:
        """Every stage-1 model is a shipped default (briefly trained: :data:`DEFAULT_WEIGHTS_NOTE`)."""
        return bool(self.models) and all(m["default"] for m in self.models.values())

    def __call__(self, observation: Observation, object_names: list[str] | None = None) -> Prediction:
        """The best ``config.top`` grasps for one single-view observation (table frame, with camera pose).

        ``object_names`` (optional) name the observation's labelled objects (label k + 1 -> name k), so
        each grasp says which object it is on by name (else by label only, when labelled)."""
        if not isinstance(observation, Observation):
            raise InputError(
                f"CADGrasp takes an Observation, got {type(observation).__name__}; build one with "
                "cadgrasp.camera.observation_from_depth / observation_from_cloud"
            )
        pts = np.asarray(observation.points_table)
        if pts.ndim != 2 or pts.shape[1] != 3 or not len(pts):
            raise InputError(f"the observation holds no (N, 3) points (got shape {pts.shape}); pass a non-empty cloud")
        if not np.all(np.isfinite(pts)):
            raise InputError("the observation has NaN or infinite points; drop invalid pixels (depth 0) first")
        rows = self._rows(len(pts))
        obs = observation if rows is None else _take(observation, rows)
        with torch_threads(self.config.threads):
            t0 = time.perf_counter()
            ranked = self.pipeline.run(obs)
            t1 = time.perf_counter()
            t = ranked.timings
            sub = dict(getattr(self.stage1, "last_timings", None) or {})
            timings = {
                "scene_network": float(sub.get("scene_network", 0.0)),
                "wrist_sampling": float(sub.get("wrist_sampling", 0.0)),
                # A stage 1 that does not split its time (the oracle) counts it all as IBS generation.
                "ibs_generation": float(sub.get("ibs_generation", t.get("stage1", 0.0) if not sub else 0.0)),
                "ibs_ranking": float(t.get("ibs_ranking", 0.0)),
                "optimization": float(t.get("inputs", 0.0) + t.get("optimization", 0.0)),
                "critic": float(t.get("critic", 0.0)),  # 0 without a critic
            }
            pred = build_prediction(
                ranked,
                obs,
                self.config.top,
                self.config.waypoints,
                object_names=object_names,
                hand_model=self._hand_model,
            )
            t2 = time.perf_counter()
        if rows is not None:  # seed rows of the cut cloud -> rows of the caller's observation
            pred.seed_index = np.where(pred.seed_index >= 0, rows[np.maximum(pred.seed_index, 0)], -1)
        timings["postprocessing"] = t2 - t1
        timings["total"] = t2 - t0
        pred.timings = timings
        return pred

    def _rows(self, n: int) -> np.ndarray | None:
        """Rows of an n-point observation kept (``config.max_points``; None: all)."""
        cap = self.config.max_points
        if cap is None or n <= cap:
            return None
        rng = np.random.default_rng(derive_seed(self.config.seed, "predict", "max_points"))
        return np.sort(rng.choice(n, size=cap, replace=False))


def _take(obs: Observation, rows: np.ndarray) -> Observation:
    """The observation restricted to ``rows`` (points, labels and pixel indices alike)."""

    def cut(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.asarray(a)[rows]

    return dataclasses.replace(
        obs, points_table=obs.points_table[rows], labels=cut(obs.labels), pixel_index=cut(obs.pixel_index)
    )
