"""``PredictConfig``: every setting of ``CADGrasp`` in one frozen dataclass."""

import dataclasses
from dataclasses import dataclass, field

from cadgrasp.errors import CadGraspError, ConfigError
from cadgrasp.kinematics.registry import DEFAULT_HAND, get_hand
from cadgrasp.pipeline import PipelineConfig
from cadgrasp.sim_eval.config import EvalConfig
from cadgrasp.stage1.learned import LearnedStage1Config


@dataclass(frozen=True)
class PredictConfig:
    """Settings of ``CADGrasp``: the hand, how many grasps, where it runs, its seed, and each stage's config.

    ``device`` and ``seed`` are the ones that count: ``__post_init__`` writes them into the stage-1 and
    pipeline configs (the seeds of stage 1, of stage 2's IBS-point draws and of its particle start), so
    one seed reproduces the whole call."""

    hand: str = DEFAULT_HAND
    """Hand of stage 2 (any registered hand; the LEAP-trained IBS drives every hand, e.g. ``allegro``
    zero-shot)."""
    top: int = 5
    """Grasps returned (K): the best ``top`` by stage-2 energy; fewer when fewer IBS pass the ranking."""
    device: str = "cpu"
    """Torch device of every stage (``cpu`` or ``cuda[:N]``)."""
    seed: int = 0
    """Seed of the whole call (wrist sampling, IBS sampling, stage-2 draws and start)."""
    max_points: int | None = 40_000
    """An observation of more points is cut to this many (seeded, uniform, without replacement) before
    stage 1: a full-resolution depth image holds ~300,000, the models were trained on draws of 20,000-40,000
    and the IBS ranking and stage 2 read every point of the cloud. None: never cut."""
    threads: int | None = None
    """torch intra-op threads during a call (restored afterwards); None: leave torch's setting. On a shared
    2-core machine one thread was faster for every model (docs/stage1.md)."""
    stage1: LearnedStage1Config = field(default_factory=LearnedStage1Config)
    """The learned stage 1 (seeds, samplers, how many wrist poses per view)."""
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    """IBS ranking and stage 2 (optimizer iterations, particles, energy weights)."""
    waypoints: EvalConfig = field(default_factory=EvalConfig)
    """The evaluator protocol whose pre-grasp opening, wrist back-off and squeeze the returned pre-grasp and
    squeeze joints follow (``pregrasp_open_m``, ``pregrasp_backoff_m``, ``squeeze_m``)."""

    def __post_init__(self) -> None:
        try:
            get_hand(self.hand)
        except CadGraspError as exc:
            raise ConfigError("PredictConfig", "hand", self.hand, str(exc)) from None
        if isinstance(self.top, bool) or not isinstance(self.top, int) or self.top < 1:
            raise ConfigError("PredictConfig", "top", self.top, "must be an integer >= 1")
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ConfigError("PredictConfig", "device", self.device, "use cpu or cuda[:N]")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError("PredictConfig", "seed", self.seed, "must be an integer >= 0")
        for name in ("max_points", "threads"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise ConfigError("PredictConfig", name, v, "must be an integer >= 1, or None")
        p = self.pipeline
        pipeline = dataclasses.replace(
            p,
            device=self.device,
            optimizer=dataclasses.replace(p.optimizer, seed=self.seed),
            inputs=dataclasses.replace(p.inputs, seed=self.seed),
        )
        object.__setattr__(self, "pipeline", pipeline)
        object.__setattr__(self, "stage1", _with(self.stage1, device=self.device, seed=self.seed))


def _with(cfg: object, **values: object) -> object:
    """``cfg`` with those of ``values`` that are fields of it replaced (others ignored)."""
    names = {f.name for f in dataclasses.fields(cfg)}  # type: ignore[arg-type]
    given = {k: v for k, v in values.items() if k in names}
    return dataclasses.replace(cfg, **given) if given else cfg  # type: ignore[type-var]
