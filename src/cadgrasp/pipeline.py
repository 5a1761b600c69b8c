"""The inference chain, in one place: stage 1 -> IBS ranking -> stage 2.

``GraspPipeline(hand, stage1, config).run(observation)`` asks stage 1 for IBS candidates, scores each
against its own cloud by force closure (``cadgrasp.ibs.ranking``; the official pipeline makes no grasp from
an IBS that fails the filter, ``PipelineConfig.skip_invalid``), asks a stage 1 that has further wrist poses
(``RoundedStage1``, the learned one) for the next ones while none passed (``PipelineConfig.ibs_rounds``),
builds stage 2's inputs from the candidates (``cadgrasp.stage2.prepare_inputs``) and optimizes every kept
candidate in one batch. The result is a
``RankedGrasps``: grasps in the table frame, best (lowest final energy) first, each with the candidate it
came from and the seconds each stage took. ``rank`` and ``optimize`` are the two halves, for callers that
batch candidates of several scenes (the oracle benchmark).
"""

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.ibs.ranking import FCConfig, score_candidate
from cadgrasp.stage1.base import RoundedStage1, ScoringStage1, Stage1
from cadgrasp.stage2.inputs import InputConfig, prepare_inputs
from cadgrasp.stage2.optimizer import IBSGraspOptimizer, OptimizerConfig
from cadgrasp.structures import GraspSet, IBSCandidate, Observation, RankedGrasps
from cadgrasp.threads import share_out


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of the IBS ranking and stage 2."""

    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    """Stage-2 optimizer (iterations, particles, energy weights, ablation switches)."""
    inputs: InputConfig = field(default_factory=InputConfig)
    """How many IBS points stage 2 samples per candidate, and their seed."""
    force_closure: FCConfig = field(default_factory=FCConfig)
    """The force-closure filter of the IBS ranking."""
    skip_invalid: bool = True
    """Make no grasp from a candidate that fails the force-closure filter (the official pipeline)."""
    ibs_rounds: int = 3
    """Rounds of candidates asked of a stage 1 that has more wrist poses (``RoundedStage1``: the learned one's
    round r is its wrist poses ranked r K .. (r + 1) K - 1, K = ``wrist_top_k``): while no candidate of the rounds
    so far passes the force-closure filter, the next round is proposed and ranked. 1: the official one round (a
    view whose K IBS all fail makes no grasp; on the full test set 42 of 180 views, against 10 of 180 with 3 rounds
    at the same success rate per grasp, docs/benchmark.md). Other stage 1s, and a pipeline with ``skip_invalid``
    False (it optimizes the invalid candidates too), propose once."""
    device: str = "cpu"
    """Torch device of stage 2 (``cpu`` or ``cuda[:N]``)."""

    def __post_init__(self) -> None:
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ConfigError("PipelineConfig", "device", self.device, "use cpu or cuda[:N]")
        r = self.ibs_rounds
        if isinstance(r, bool) or not isinstance(r, int) or r < 1:
            raise ConfigError("PipelineConfig", "ibs_rounds", r, "must be an integer >= 1 (1: the official one round)")


def rank_by_force_closure(
    candidates: list[IBSCandidate], force_closure: FCConfig, threads: int | None = None
) -> list[IBSCandidate]:
    """The candidates with their force-closure fields filled (ranked ones are kept as they are), in order.

    ``threads`` (None: torch's intra-op threads) score candidates at once: a score is NumPy and SciPy work (KD-tree
    queries, eigen-decompositions, array arithmetic) that runs outside Python's lock, and each candidate's score
    depends only on the candidate, so the results are those of one thread (tested)."""
    todo = [i for i, c in enumerate(candidates) if not c.ranked]
    n = max(1, min(len(todo), torch.get_num_threads() if threads is None else threads))
    out = list(candidates)

    def score(k: int, n: int) -> None:
        for i in todo[k::n]:
            out[i] = score_candidate(candidates[i], force_closure)

    share_out(score, n)
    return out


def propose_ranked(
    stage1: Stage1, observation: Observation | None, rounds: int, force_closure: FCConfig
) -> tuple[list[IBSCandidate], dict[str, float], int]:
    """Stage 1's candidates ranked by force closure, round after round (``PipelineConfig.ibs_rounds``) until one
    passes the filter or ``rounds`` were proposed (a stage 1 without rounds: once), all rounds' candidates in
    order; the seconds of ``stage1`` (every round's proposal) and ``ibs_ranking``; and the rounds proposed.

    A ``ScoringStage1`` scores its candidates while it makes them (the learned one's idle CPU worker during its
    last sampling wave): the same scores; the scoring it did while still sampling is counted in ``stage1``'s wall
    time, the rest in ``ibs_ranking``."""
    timings = {"stage1": 0.0, "ibs_ranking": 0.0}
    rounded = isinstance(stage1, RoundedStage1)
    scoring = isinstance(stage1, ScoringStage1)
    out: list[IBSCandidate] = []
    done = 0
    for r in range(rounds if rounded else 1):
        t0 = time.perf_counter()
        scored_s = 0.0  # of the proposal's seconds, those after its last candidate, spent only scoring
        if scoring:
            cands, scored_s = stage1.propose_round_scored(observation, r, lambda c: score_candidate(c, force_closure))
        else:
            cands = stage1.propose_round(observation, r) if rounded else stage1.propose(observation)
        t1 = time.perf_counter()
        ranked = rank_by_force_closure(cands, force_closure)  # what stage 1 did not score
        timings["stage1"] += t1 - t0 - scored_s
        timings["ibs_ranking"] += time.perf_counter() - t1 + scored_s
        if not cands:
            break
        out += ranked
        done += 1
        if any(c.valid for c in ranked):
            break
    return out, timings, done


class GraspPipeline:
    """Stage 1 -> IBS ranking -> stage 2 for one hand (see the module docstring)."""

    def __init__(self, hand: str, stage1: Stage1 | None = None, config: PipelineConfig | None = None) -> None:
        self.cfg = config or PipelineConfig()
        self.stage1 = stage1
        self.optimizer = IBSGraspOptimizer(hand, self.cfg.optimizer, self.cfg.device)

    @property
    def hand(self) -> str:
        return self.optimizer.spec.name

    def rank(self, candidates: list[IBSCandidate]) -> list[IBSCandidate]:
        """``rank_by_force_closure`` with this pipeline's filter."""
        return rank_by_force_closure(candidates, self.cfg.force_closure)

    def optimize(self, candidates: list[IBSCandidate], timings: dict[str, float] | None = None) -> RankedGrasps:
        """Stage 2 on the candidates (ranked first if they are not), one batch; see ``RankedGrasps``."""
        timings = dict(timings or {})
        t0 = time.perf_counter()
        ranked = self.rank(candidates)
        if any(not c.ranked for c in candidates):
            timings["ibs_ranking"] = timings.get("ibs_ranking", 0.0) + time.perf_counter() - t0
        keep = [i for i, c in enumerate(ranked) if c.valid or not self.cfg.skip_invalid]
        skipped = np.setdiff1d(np.arange(len(ranked)), keep).astype(np.int64)
        if not keep:
            return self._empty(ranked, skipped, timings)
        sel = [ranked[i] for i in keep]
        t0 = time.perf_counter()
        inp = prepare_inputs(sel, self.cfg.inputs, self.cfg.device, observed=self.cfg.optimizer.weights.observed > 0)
        timings["inputs"] = time.perf_counter() - t0
        res = self.optimizer.optimize(inp, [c.ibs.target for c in sel])
        timings["optimization"] = res.seconds
        order = np.argsort(res.energy, kind="stable")
        return RankedGrasps(
            grasps=res.grasps.subset(order),
            energy=res.energy[order],
            candidate_index=np.asarray(keep, dtype=np.int64)[order],
            terms={k: v[order] for k, v in res.terms.items()},
            timings=timings,
            skipped=skipped,
            candidates=ranked,
        )

    def run(self, observation: Observation | None) -> RankedGrasps:
        """Stage 1 on one observation (``propose_ranked``: ``ibs_rounds`` rounds at most), then ``optimize``."""
        if self.stage1 is None:
            raise InputError("this GraspPipeline has no stage 1; pass one, or call optimize(candidates)")
        # a pipeline that optimizes invalid candidates too has nothing to look further for
        rounds = self.cfg.ibs_rounds if self.cfg.skip_invalid else 1
        ranked, timings, _ = propose_ranked(self.stage1, observation, rounds, self.cfg.force_closure)
        return self.optimize(ranked, timings)

    def _empty(self, ranked: list[IBSCandidate], skipped: np.ndarray, timings: dict[str, float]) -> RankedGrasps:
        spec = self.optimizer.spec
        grasps = GraspSet(
            spec.name,
            spec.joint_names,
            np.zeros((0, 4, 4)),
            np.zeros((0, spec.num_joints)),
            score=np.zeros(0),
            target=[],
            point=np.zeros((0, 3)),
        )
        return RankedGrasps(grasps, np.zeros(0), np.zeros(0, np.int64), {}, timings, skipped, ranked)
