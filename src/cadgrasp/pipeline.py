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

from cadgrasp.configs import check_fields
from cadgrasp.errors import ConfigError, InputError
from cadgrasp.ibs.ranking import FCConfig, score_candidate
from cadgrasp.stage1.base import RoundedStage1, ScoringStage1, Stage1
from cadgrasp.stage2.inputs import InputConfig, prepare_inputs
from cadgrasp.stage2.optimizer import IBSGraspOptimizer, OptimizationResult, OptimizerConfig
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
    critic: str | None = None
    """The grasp critic (``cadgrasp.critic``: P(strict success) from the observed cloud): ``default`` (the shipped
    weights), a model or run folder, or None (no critic: stage 2's energy alone ranks, the official rule)."""
    critic_particles: bool = True
    """With a critic: keep, of each IBS's k particles, the one the critic finds most likely to hold (else the lowest
    final energy)."""
    critic_candidates: bool = True
    """With a critic: order the grasps of a view's candidates by the critic's probability (else by energy)."""
    critic_retry_below: float = 0.0
    """With a critic and a stage 1 that has more wrist poses: while the best grasp's probability is below this, the
    next round of wrist poses is optimized too (within ``ibs_rounds`` rounds and ``critic_budget_s``); 0: never."""
    critic_budget_s: float = 10.0
    """Seconds after which no further round is started for ``critic_retry_below``."""

    def __post_init__(self) -> None:
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ConfigError("PipelineConfig", "device", self.device, "use cpu or cuda[:N]")
        r = self.ibs_rounds
        if isinstance(r, bool) or not isinstance(r, int) or r < 1:
            raise ConfigError("PipelineConfig", "ibs_rounds", r, "must be an integer >= 1 (1: the official one round)")
        if self.critic is not None and (not isinstance(self.critic, str) or not self.critic or self.critic == "none"):
            raise ConfigError("PipelineConfig", "critic", self.critic, "use 'default', a model folder, or None")
        check_fields(self, "[0, 1]", "critic_retry_below")
        check_fields(self, "> 0", "critic_budget_s", unit="[s]")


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
        self.critic = None
        if self.cfg.critic is not None:
            from cadgrasp.critic.scoring import Critic  # only a pipeline with a critic loads it

            self.critic = Critic(self.cfg.critic, self.optimizer.spec.name, self.cfg.device)

    @property
    def hand(self) -> str:
        return self.optimizer.spec.name

    def rank(self, candidates: list[IBSCandidate]) -> list[IBSCandidate]:
        """``rank_by_force_closure`` with this pipeline's filter."""
        return rank_by_force_closure(candidates, self.cfg.force_closure)

    def optimize(
        self,
        candidates: list[IBSCandidate],
        timings: dict[str, float] | None = None,
        observation: Observation | list[Observation | None] | None = None,
    ) -> RankedGrasps:
        """Stage 2 on the candidates (ranked first if they are not), one batch; see ``RankedGrasps``.

        With a critic, ``observation`` is what the camera saw (one for every candidate, or one per candidate); a
        candidate without one is judged against its own cloud, which must then be an observed one."""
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
        keep_idx = np.asarray(keep, dtype=np.int64)
        if self.critic is None:
            return _ranked(res, res.chosen, keep_idx, None, False, timings, skipped, ranked)
        t0 = time.perf_counter()
        obs = observation if isinstance(observation, list) else [observation] * len(ranked)
        if len(obs) != len(ranked):
            raise InputError(f"{len(obs)} observations for {len(ranked)} candidates; give one, or one per candidate")
        prob = self._critic_probability(res, sel, [obs[i] for i in keep])  # (I, k)
        timings["critic"] = time.perf_counter() - t0
        pick = np.argmax(prob, axis=1) if self.cfg.critic_particles else res.chosen
        out = _ranked(res, pick, keep_idx, prob, self.cfg.critic_candidates, timings, skipped, ranked)
        out.without_critic = _ranked(res, res.chosen, keep_idx, prob, False, timings, skipped, ranked)
        return out

    def _critic_probability(
        self, res: OptimizationResult, cands: list[IBSCandidate], obs: list[Observation | None]
    ) -> np.ndarray:
        """(I, k) the critic's P(strict success) of every particle, each read against what the camera saw."""
        k = res.all_energy.shape[1]
        clouds, cams = [], []
        for c, o in zip(cands, obs):
            if o is not None:
                pts, cam = o.points_table, o.camera_centre_table
            elif c.cloud_source == "observed":
                pts, cam = c.cloud, c.viewpoint
            else:
                raise InputError(
                    "the critic reads what a camera saw, and this candidate's cloud is the complete scene: pass the "
                    "observation to GraspPipeline.optimize(candidates, observation=...)"
                )
            clouds += [self.critic.local_cloud(pts, c.ibs.T_table_ibs[:3, 3])] * k
            cams.append(cam)
        # the camera direction only where every candidate has its camera (the critic reads zeros otherwise)
        per_particle = None if any(c is None for c in cams) else np.repeat(np.asarray(cams, np.float64), k, axis=0)
        terms = {n: v.reshape(-1) for n, v in res.all_terms.items()}
        return self.critic.probability(res.particles, clouds, per_particle, terms).reshape(len(cands), k)

    def run(self, observation: Observation | None) -> RankedGrasps:
        """Stage 1 on one observation (``propose_ranked``: ``ibs_rounds`` rounds at most), then ``optimize``."""
        if self.stage1 is None:
            raise InputError("this GraspPipeline has no stage 1; pass one, or call optimize(candidates)")
        # a pipeline that optimizes invalid candidates too has nothing to look further for
        rounds = self.cfg.ibs_rounds if self.cfg.skip_invalid else 1
        t0 = time.perf_counter()
        ranked, timings, done = propose_ranked(self.stage1, observation, rounds, self.cfg.force_closure)
        out = self.optimize(ranked, timings, observation)
        # the critic's retry: while the best grasp is unlikely to hold, the next wrist poses too (as the IBS rounds)
        while (
            self.critic is not None
            and self.cfg.critic_retry_below > 0
            and isinstance(self.stage1, RoundedStage1)
            and done < rounds
            and time.perf_counter() - t0 < self.cfg.critic_budget_s
            and (not len(out) or float(out.success_probability.max()) < self.cfg.critic_retry_below)
        ):
            t1 = time.perf_counter()
            more = self.stage1.propose_round(observation, done)
            done += 1
            if not more:
                break
            extra = self.optimize(more, {"stage1": time.perf_counter() - t1}, observation)
            out = merge_ranked(out, extra, self.cfg.critic_candidates)
        return out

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


def _ranked(
    res: OptimizationResult,
    pick: np.ndarray,
    keep: np.ndarray,
    prob: np.ndarray | None,
    by_critic: bool,
    timings: dict[str, float],
    skipped: np.ndarray,
    candidates: list[IBSCandidate],
) -> RankedGrasps:
    """The ``RankedGrasps`` of particle ``pick[i]`` (I,) of each optimized IBS i (candidate ``keep[i]``), ordered by
    the critic's probability ``prob`` (I, k), then energy (``by_critic``), or by energy."""
    rows = np.arange(len(pick))
    e = res.all_energy[rows, pick]
    p = None if prob is None else prob[rows, pick]
    order = np.lexsort((e, -p)) if by_critic else np.argsort(e, kind="stable")
    return RankedGrasps(
        grasps=res.particles.subset((rows * res.all_energy.shape[1] + pick)[order]),  # scores: -energy
        energy=e[order],
        candidate_index=keep[order],
        terms={n: v[rows, pick][order] for n, v in res.all_terms.items()},
        timings=timings,
        skipped=skipped,
        candidates=candidates,
        success_probability=None if p is None else p[order],
    )


def merge_ranked(a: RankedGrasps, b: RankedGrasps, by_critic: bool) -> RankedGrasps:
    """Two rounds' results as one: ``b``'s candidates after ``a``'s, the grasps re-ordered (by the critic's
    probability, then energy; or by energy), the seconds summed per stage."""
    n = len(a.candidates)
    grasps = GraspSet(
        a.grasps.hand,
        a.grasps.joint_names,
        np.concatenate([a.grasps.T_table_wrist, b.grasps.T_table_wrist]),
        np.concatenate([a.grasps.q, b.grasps.q]),
        np.concatenate([a.grasps.score, b.grasps.score]) if a.grasps.score is not None else None,
        (a.grasps.target or [None] * len(a)) + (b.grasps.target or [None] * len(b)),
        np.concatenate([a.grasps.point, b.grasps.point]) if a.grasps.point is not None else None,
    )
    energy = np.concatenate([a.energy, b.energy])
    prob = None
    if a.success_probability is not None and b.success_probability is not None:
        prob = np.concatenate([a.success_probability, b.success_probability])
    order = np.lexsort((energy, -prob)) if by_critic and prob is not None else np.argsort(energy, kind="stable")
    timings = dict(a.timings)
    for key, v in b.timings.items():
        timings[key] = timings.get(key, 0.0) + v
    terms = {k: np.concatenate([v, b.terms[k]])[order] for k, v in a.terms.items() if k in b.terms}
    out = RankedGrasps(
        grasps.subset(order),
        energy[order],
        np.concatenate([a.candidate_index, b.candidate_index + n])[order],
        terms,
        timings,
        np.concatenate([a.skipped, b.skipped + n]),
        a.candidates + b.candidates,
        None if prob is None else prob[order],
    )
    if a.without_critic is not None and b.without_critic is not None:
        out.without_critic = merge_ranked(a.without_critic, b.without_critic, False)
    return out
