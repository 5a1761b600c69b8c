"""The learned stage 1: one depth view -> scene network -> seeds -> wrist-pose diffusion -> top-k -> IBS diffusion.

The official inference chain (``shared/reference/official-implementation.md`` sections 3-4; paper 3.2-3.3):

1. **Scene network** on the view's points in the camera frame (camera' = camera: no augmentation at inference)
   with their pixel indices and the image size (a range-image network, ``docs/stage1.md``); seeds by the
   official rule (:func:`cadgrasp.models.scene_seeds.select_seeds`: graspness on predicted object points,
   FPS of ``n_seeds``).
2. **Wrist-pose diffusion**: one pose per seed, score = log p + ``graspness_scale`` x graspness(seed); the
   ``wrist_top_k`` best form the IBS frames T_camera_ibs = [R_camera_ibs | seed point] (CADGrasp keeps only
   R and the raw seed point; the sampled translation and joints are what the one-stage baseline uses).
3. **IBS diffusion**: per frame ``ibs_per_wrist`` samples conditioned on the observed cloud voxelized in the
   frame; each becomes an ``IBSCandidate`` against the observation's table-frame cloud.

Inputs are built by the training datasets' own functions (:func:`cadgrasp.models.inputs.scene_net_inputs`,
:func:`cadgrasp.models.inputs.condition_grids`). Training drew ``n_points`` pixels with replacement
from the cropped view (20,000 for the shipped scene net, 40,000 for the IBS conditions); an observation is such a
draw (``view_to_observation``: 40,000), so each model sees the observation's points, cut without replacement to
the size its model was trained with when there are more (a uniform subset of a with-replacement draw is again
one) and all of them when there are fewer.

Determinism: every random choice (subsets, seed FPS start, wrist noise, the IBS noise of candidate j) comes from
``derive_seed(config.seed, "learned_stage1", purpose[, j])``; the same models, observation, seed and device give
the same candidates.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.ibs.grid import IBSGrid
from cadgrasp.kinematics.registry import get_hand
from cadgrasp.models.ibs_diffusion import IBSDiffusion, sampling_layout
from cadgrasp.models.inputs import (
    IBS_CONDITION_POINTS,
    SCENE_NET_POINTS,
    condition_grids,
    scene_net_inputs,
)
from cadgrasp.models.loading import trained_points
from cadgrasp.models.scene_net import SceneNet
from cadgrasp.models.scene_seeds import inference_graspness, select_seeds
from cadgrasp.models.wrist_diffusion import WristDiffusion
from cadgrasp.seeds import derive_seed
from cadgrasp.stage1.learned_models import LearnedModels
from cadgrasp.stage1.observation import check_observation
from cadgrasp.structures import IBSCandidate, Observation, WristPoseCandidates
from cadgrasp.threads import torch_threads

WRIST_SAMPLERS = ("fast", "ode")
IBS_SAMPLERS = ("auto", "fast", "ancestral", "template", "single_pass")
TIMING_KEYS = ("scene_network", "wrist_sampling", "ibs_generation")
"""Keys of ``LearnedStage1.last_timings`` [s], the paper's runtime-table rows of stage 1: the network with its
inputs and the seed rule; one wrist sample per seed and the ranking; the condition grids, IBS sampling and
decoding of every candidate."""


@dataclass(frozen=True)
class LearnedStage1Config:
    """Settings of the learned stage 1 (the models' own settings are in their weights' configs)."""

    n_seeds: int = 1024
    """Seed points per view, one wrist sample each (official 1,024)."""
    wrist_top_k: int = 5
    """Best wrist poses per view that become IBS frames (the paper's 5)."""
    wrist_sampler: str = "fast"
    """``fast`` (few-step DPM-Solver++ with the exact likelihood) or ``ode`` (the official 200-step
    probability-flow ODE, closed-form trace)."""
    wrist_steps: int | None = None
    """Steps of the wrist sampler (None: the model's ``fast_steps`` / ``ode_steps``)."""
    graspness_scale: float = 5.0
    """Wrist score = log p + graspness_scale x predicted log graspness of the seed (official 5)."""
    min_seed_height_m: float | None = 0.005
    """Points less than this above the table plane [m] are never seeds (nor score graspness), whatever the
    network's objectness says. The table pose is known at inference (given, or fitted by ``cadgrasp.camera``),
    and a grasp seeded on the table top only makes a hand in the table. None: the official rule alone
    (predicted objectness)."""
    ibs_sampler: str = "auto"
    """``auto`` (``template`` for an IBS model with a hand prior, ``single_pass`` for a single-pass model, else
    ``fast``), ``fast`` (few-step from noise, eta 0), ``ancestral`` (official 50 steps from noise), ``template``
    (SDEdit from the template bisector, an IBS model with a hand prior: ``IBSDiffusion.sample``; on the full test
    set more of its grasps hold than with ``fast``, docs/benchmark.md) or ``single_pass`` (only for an IBS model
    trained with ``mode = "single_pass"``, the ablation, which can run nothing else)."""
    ibs_template_start_t: float | None = None
    """Where the ``template`` sampler starts (None: the model's ``template_start_t``, 0.4 for the shipped one)."""
    ibs_steps: int | None = None
    """Steps of the IBS sampler (None: the model's ``fast_steps`` / ``sample_steps``)."""
    ibs_occupancy_budget: int | None = None
    """Surface voxels the IBS sampler's projection keeps (``IBSDiffusion.sample``; not official, None = the official
    sign rule). 2,967 is the median of data/train's labels."""
    ibs_per_wrist: int = 1
    """IBS samples per wrist pose (the release: 1, so ``wrist_top_k`` candidates per view)."""
    ibs_workers: int | None = None
    """IBS candidates sampled at once on the CPU, each in its own thread with torch's threads shared out among them
    (a candidate's UNet pass at batch 1 keeps only about one core busy). None: as many as torch has threads, at most
    the candidates; 1: one after the other with all threads. A candidate's sample depends on the threads it gets,
    not on the order the workers finish in. On CUDA always one after the other."""
    scene_points: int | None = None
    """Points the scene network sees at most (None: its training ``n_points`` from its record, else 20,000)."""
    ibs_points: int | None = None
    """Points voxelized into each IBS condition at most (None: the IBS model's training ``n_points``, else 40,000)."""
    seed: int = 0
    """Base seed of every random choice (module docstring)."""
    device: str = "cpu"
    """torch device of the three models (``cpu`` or ``cuda[:N]``)."""

    def __post_init__(self) -> None:
        own = "LearnedStage1Config"
        for name in ("n_seeds", "wrist_top_k", "ibs_per_wrist"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(own, name, v, "must be an integer >= 1")
        for name in ("wrist_steps", "ibs_steps", "scene_points", "ibs_points", "ibs_occupancy_budget", "ibs_workers"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise ConfigError(own, name, v, "must be an integer >= 1, or None (the model's own)")
        if self.wrist_top_k > self.n_seeds:
            raise ConfigError(own, "wrist_top_k", self.wrist_top_k, f"must be <= n_seeds = {self.n_seeds}")
        if self.wrist_sampler not in WRIST_SAMPLERS:
            raise ConfigError(own, "wrist_sampler", self.wrist_sampler, f"use one of {', '.join(WRIST_SAMPLERS)}")
        if self.ibs_sampler not in IBS_SAMPLERS:
            raise ConfigError(own, "ibs_sampler", self.ibs_sampler, f"use one of {', '.join(IBS_SAMPLERS)}")
        t0 = self.ibs_template_start_t
        if t0 is not None and (isinstance(t0, bool) or not isinstance(t0, int | float) or not 0.0 < t0 <= 1.0):
            raise ConfigError(own, "ibs_template_start_t", t0, "must be in (0, 1], or None (the model's own)")
        if self.min_seed_height_m is not None and not (
            isinstance(self.min_seed_height_m, (int, float)) and np.isfinite(self.min_seed_height_m)
        ):
            raise ConfigError(own, "min_seed_height_m", self.min_seed_height_m, "must be a finite height [m] or None")
        if not (isinstance(self.graspness_scale, (int, float)) and np.isfinite(self.graspness_scale)):
            raise ConfigError(own, "graspness_scale", self.graspness_scale, "must be a finite number (official 5)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ConfigError(own, "seed", self.seed, "must be an integer")
        if not isinstance(self.device, str) or not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ConfigError(own, "device", self.device, "use cpu or cuda[:N]")


@dataclass
class LearnedWristSamples:
    """Every wrist sample of one view (one per seed), table frame, best score first (``[0]`` is the argmax the
    one-stage DexGraspNet 2.0 baseline keeps). S = number of seeds, J = the joint head's joints."""

    rotation: np.ndarray
    """(S, 3, 3) R_table_ibs: the sampled IBS (palm) frame rotation, projected to SO(3)."""
    point: np.ndarray
    """(S, 3) [m] the seed point (the IBS frame's origin, as the official CADGrasp)."""
    wrist_translation: np.ndarray
    """(S, 3) [m] the sampled wrist (hand root) translation t_table_wrist (the one-stage baseline's)."""
    joints: np.ndarray
    """(S, J) [rad] the joint head's angles for the sampled pose, in the hand spec's joint order."""
    score: np.ndarray
    """(S,) the ranking score log_prob + graspness_scale x graspness (descending)."""
    log_prob: np.ndarray
    """(S,) log p of the 12-D pose vector [nats] under the sampler's ODE."""
    graspness: np.ndarray
    """(S,) the seed's predicted log graspness (log(1e-3) on predicted non-object points)."""
    seed_index: np.ndarray
    """(S,) int64 row of the seed point in the observation."""

    def __len__(self) -> int:
        return int(len(self.score))

    def top(self, k: int) -> LearnedWristSamples:
        """The ``k`` best samples (all when fewer)."""
        return self.slice(0, k)

    def slice(self, start: int, stop: int) -> LearnedWristSamples:
        """The samples ranked ``start`` .. ``stop`` - 1 (fewer, or none, past the last)."""
        return LearnedWristSamples(**{f: getattr(self, f)[start:stop] for f in self.__dataclass_fields__})

    def T_table_ibs(self) -> np.ndarray:
        """(S, 4, 4) the IBS frames [R_table_ibs | seed point]."""
        T = np.tile(np.eye(4), (len(self), 1, 1))
        T[:, :3, :3], T[:, :3, 3] = self.rotation, self.point
        return T

    def T_table_wrist(self, hand: str) -> np.ndarray:
        """(S, 4, 4) sampled hand-root poses of ``hand``: R_table_wrist = R_table_ibs R_root_palm^T (the palm
        alignment of the hand spec; identity for LEAP), translation ``wrist_translation``."""
        spec = get_hand(hand)
        if spec.num_joints != self.joints.shape[1]:
            raise InputError(
                f"the wrist model's joint head gives {self.joints.shape[1]} joints but hand {spec.name!r} has "
                f"{spec.num_joints}; use the hand the wrist model was trained on"
            )
        T = np.tile(np.eye(4), (len(self), 1, 1))
        T[:, :3, :3] = self.rotation @ spec.T_root_palm_np[:3, :3].T
        T[:, :3, 3] = self.wrist_translation
        return T

    def candidates(self, k: int | None = None) -> WristPoseCandidates:
        """The best ``k`` (all) as wrist-pose candidates (table frame, score, seed index)."""
        s = self if k is None else self.top(k)
        return WristPoseCandidates(s.rotation.copy(), s.point.copy(), s.score.copy(), s.seed_index.copy(), "table")


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


class LearnedStage1:
    """Observation -> IBS candidates with the three learned models (module docstring). A ``Stage1``."""

    def __init__(
        self,
        scene_net: SceneNet,
        wrist: WristDiffusion,
        ibs: IBSDiffusion,
        config: LearnedStage1Config | None = None,
        records: dict[str, dict] | None = None,
    ) -> None:
        """Models already built (moved to ``config.device``, eval mode); ``from_pretrained`` loads them.
        ``records``: training records (config.json ``extra``) by ``scene_net`` / ``ibs_diffusion``, for the
        cloud sizes the models were trained with."""
        self.cfg = config or LearnedStage1Config()
        LearnedModels(scene_net, wrist, ibs, records or {})  # checks the three fit together
        single = ibs.config.mode == "single_pass"
        sampler = self.cfg.ibs_sampler
        if sampler == "auto":
            sampler = "single_pass" if single else ibs.default_sampler
        self.ibs_sampler = sampler
        """The IBS sampler used (``ibs_sampler`` with ``auto`` resolved for this IBS model)."""
        if single != (sampler == "single_pass"):
            raise ConfigError(
                "LearnedStage1Config",
                "ibs_sampler",
                self.cfg.ibs_sampler,
                "the IBS model is a single-pass model: use ibs_sampler='single_pass'"
                if single
                else "single_pass needs an IBS model trained with mode='single_pass'; use fast or ancestral",
            )
        if sampler == "template" and ibs.config.hand_prior is None:
            raise ConfigError(
                "LearnedStage1Config",
                "ibs_sampler",
                "template",
                "needs an IBS model trained with a hand prior (IBSDiffusionConfig.hand_prior); use fast or ancestral",
            )
        dev = self.cfg.device
        self.scene_net, self.wrist, self.ibs = (m.to(dev).eval() for m in (scene_net, wrist, ibs))
        # the samplers run the UNet in their layout (channels-last 3-D on the CPU): its weights are moved there once
        # here instead of there and back on every sample call (~14 ms per IBS candidate; the same numbers)
        self.ibs.to(memory_format=sampling_layout(torch.device(dev)))
        records = records or {}
        self.scene_points = trained_points(records.get("scene_net", {}), self.cfg.scene_points, SCENE_NET_POINTS)
        """Points the scene network sees at most (its training cloud size)."""
        self.ibs_points = trained_points(records.get("ibs_diffusion", {}), self.cfg.ibs_points, IBS_CONDITION_POINTS)
        """Points voxelized into an IBS condition at most (the IBS model's training cloud size)."""
        self.grid = IBSGrid(ibs.config.resolution, ibs.config.extent_m)
        self.last_timings: dict[str, float] = {}
        """Seconds of the last call per stage (:data:`TIMING_KEYS`; ``sample_wrists`` fills the first two)."""
        self._wrists: tuple[Observation | None, LearnedWristSamples] | None = None
        """The observation of the last round 0 and its wrist samples (``propose_round``'s later rounds)."""

    def reseeded(self, seed: int) -> LearnedStage1:
        """A stage 1 on the same models with another seed; the cloud sizes read from the training records are pinned,
        so the copy sees what this one does."""
        cfg = replace(self.cfg, seed=seed, scene_points=self.scene_points, ibs_points=self.ibs_points)
        return LearnedStage1(self.scene_net, self.wrist, self.ibs, cfg)

    @classmethod
    def from_pretrained(
        cls,
        scene: str | Path | SceneNet = "default",
        wrist: str | Path | WristDiffusion = "default",
        ibs: str | Path | IBSDiffusion = "default",
        config: LearnedStage1Config | None = None,
    ) -> LearnedStage1:
        """Each model from a run / weights folder, ``"default"`` (the shipped weights) or an instance
        (:meth:`cadgrasp.stage1.learned_models.LearnedModels.load`, which refuses a scene network the wrist model
        was not trained on); then the sampler on them."""
        cfg = config or LearnedStage1Config()
        m = LearnedModels.load(scene, wrist, ibs, cfg.device)
        return cls(m.scene_net, m.wrist, m.ibs, cfg, records=m.records)

    def check_observation(self, observation: Observation | None) -> Observation:
        """The observation if the scene network can read it, else an ``InputError`` naming what is missing
        (:func:`cadgrasp.stage1.observation.check_observation`)."""
        return check_observation(observation)

    # ------------------------------------------------------------------------------------------ stages
    def _seed(self, purpose: str, *keys: int) -> int:
        return derive_seed(self.cfg.seed, "learned_stage1", purpose, *keys)

    def _subset(self, n: int, cap: int, purpose: str) -> np.ndarray:
        """Rows of an n-point observation a model sees: all when n <= cap, else a seeded uniform subset (sorted)."""
        if n <= cap:
            return np.arange(n)
        return np.sort(np.random.default_rng(self._seed(purpose)).choice(n, size=cap, replace=False))

    def scene_inputs(self, observation: Observation | None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The observation rows (M,) the scene network sees (cut to ``scene_points``) and its inputs built as
        ``ViewCloudDataset`` builds them without augmentation: ``points`` (M, 3) float32 [m] camera frame,
        ``pixel_index`` (M,) int64, ``image_hw`` (2,) int64."""
        obs = self.check_observation(observation)
        rows = self._subset(len(obs), self.scene_points, "scene_points")
        view = replace(obs, points_table=obs.points_table[rows], pixel_index=obs.pixel_index[rows], labels=None)
        return rows, scene_net_inputs(view, (int(obs.image_hw[0]), int(obs.image_hw[1])))

    def sample_wrists(self, observation: Observation | None) -> LearnedWristSamples:
        """Scene network, seeds and one wrist sample per seed, all of them, table frame, best first.

        Fills ``last_timings`` ``scene_network`` (the network and the seed rule) and ``wrist_sampling``."""
        obs = self.check_observation(observation)
        cfg, dev = self.cfg, self.cfg.device
        self.last_timings = {}
        _sync(dev)
        t0 = time.perf_counter()
        rows, arr = self.scene_inputs(obs)
        points = torch.from_numpy(arr["points"]).to(dev)
        pix = torch.from_numpy(arr["pixel_index"]).to(dev)
        with torch.no_grad():
            height = torch.from_numpy(arr["height"]).to(dev)[None]
            out = self.scene_net(points[None], pix[None], tuple(arr["image_hw"].tolist()), height=height).for_view(0)
            low = None
            if cfg.min_seed_height_m is not None:
                z = torch.from_numpy(np.ascontiguousarray(obs.points_table[rows, 2])).to(dev)
                low = z < cfg.min_seed_height_m
            graspness = inference_graspness(out, low)
            idx = select_seeds(points, out, cfg.n_seeds, seed=self._seed("seeds"), edge=low)
        _sync(dev)
        t1 = time.perf_counter()
        gen = torch.Generator().manual_seed(self._seed("wrist"))  # the wrist model draws its noise on the CPU
        feats, seed_pts, g = out.features[idx].float(), points[idx], graspness[idx].float()
        if cfg.wrist_sampler == "fast":
            s = self.wrist.sample_fast(feats, seed_pts, steps=cfg.wrist_steps, generator=gen)
        else:
            s = self.wrist.sample_ode(feats, seed_pts, steps=cfg.wrist_steps, generator=gen, trace="closed_form")
        score = s.log_prob + cfg.graspness_scale * g
        order = torch.argsort(score, descending=True, stable=True)
        _sync(dev)
        t2 = time.perf_counter()
        self.last_timings = {"scene_network": t1 - t0, "wrist_sampling": t2 - t1}

        def np64(x: torch.Tensor) -> np.ndarray:
            return x[order].detach().double().cpu().numpy()

        T = np.asarray(obs.T_table_camera, dtype=np.float64)
        seed_rows = rows[idx[order].cpu().numpy()]
        return LearnedWristSamples(
            rotation=T[:3, :3] @ np64(s.R_camera_ibs),
            point=np.asarray(obs.points_table, dtype=np.float64)[seed_rows],
            wrist_translation=np64(s.t_camera_wrist) @ T[:3, :3].T + T[:3, 3],
            joints=np64(s.joints),
            score=np64(score),
            log_prob=np64(s.log_prob),
            graspness=np64(g),
            seed_index=seed_rows.astype(np.int64),
        )

    def wrist_poses(self, observation: Observation | None) -> WristPoseCandidates:
        """The ``wrist_top_k`` best wrist poses of the view as IBS frames (table frame, score, seed row)."""
        return self.sample_wrists(observation).candidates(self.cfg.wrist_top_k)

    def condition_grids(self, observation: Observation, T_table_ibs: np.ndarray) -> np.ndarray:
        """(M, 1, R, R, R) the IBS model's conditions: the observation's points (cut to ``ibs_points``) voxelized
        in each frame T_table_ibs (M, 4, 4), as ``IBSGridDataset`` builds them."""
        pts = np.asarray(observation.points_table)
        rows = self._subset(len(pts), self.ibs_points, "ibs_points")
        return condition_grids(pts[rows], T_table_ibs, self.grid)

    def propose(self, observation: Observation | None) -> list[IBSCandidate]:
        """``wrist_top_k`` x ``ibs_per_wrist`` unranked IBS candidates, wrist by wrist (best first), each with the
        observation's table-frame cloud (``observed``) and ``wrist_index`` = its wrist pose's rank: round 0 of
        ``propose_round``."""
        return self.propose_round(observation, 0)

    def propose_round(self, observation: Observation | None, round_index: int) -> list[IBSCandidate]:
        """The candidates of the wrist poses ranked r K .. (r + 1) K - 1 (r = ``round_index``, K = ``wrist_top_k``),
        ``ibs_per_wrist`` each (a ``RoundedStage1``; ``cadgrasp.pipeline.propose_ranked`` asks for round r + 1
        while none of rounds 0..r passed the force-closure filter). Round 0 runs the scene network and the wrist
        sampler (and resets ``last_timings``); a later round of the same observation object reuses its wrist
        samples and adds its seconds to ``last_timings["ibs_generation"]``. Candidate j of round r (j counted over
        all rounds) draws its noise from the same seed whichever rounds are asked for. []: no wrist poses left."""
        return self._round(observation, round_index, None)[0]

    def propose_round_scored(
        self, observation: Observation | None, round_index: int, score: Callable[[IBSCandidate], IBSCandidate]
    ) -> tuple[list[IBSCandidate], float]:
        """``propose_round`` with ``score`` applied to every candidate as soon as its IBS is sampled, on the
        sampling workers (a ``ScoringStage1``; the CPU with more than one worker, else the candidates come back
        unranked). A score is queued behind the samples not yet started, so it only takes a worker that has no
        sample left: with 2 workers the fifth candidate is sampled alone and the other worker scores the first
        four meanwhile. The same candidates and scores as ``propose_round`` + ``score`` (each depends only on its
        candidate). Also returns the seconds from the last sample's end to the last score's, which
        ``last_timings["ibs_generation"]`` does not count (the ranking's; what it scored during sampling is
        counted in the sampling's wall time)."""
        return self._round(observation, round_index, score)

    def _round(
        self,
        observation: Observation | None,
        round_index: int,
        score: Callable[[IBSCandidate], IBSCandidate] | None,
    ) -> tuple[list[IBSCandidate], float]:
        if isinstance(round_index, bool) or not isinstance(round_index, int) or round_index < 0:
            raise InputError(f"round_index must be an integer >= 0, got {round_index!r}")
        cached = self._wrists
        if round_index == 0 or cached is None or cached[0] is not observation:
            cached = (observation, self.sample_wrists(observation))  # resets last_timings
            self._wrists = cached
        K = self.cfg.wrist_top_k
        wrists = cached[1].slice(round_index * K, (round_index + 1) * K)
        if not len(wrists):
            return [], 0.0
        return self._ibs_candidates(observation, wrists, round_index * K, score)

    def _ibs_candidates(
        self,
        observation: Observation,
        wrists: LearnedWristSamples,
        first_wrist: int,
        score: Callable[[IBSCandidate], IBSCandidate] | None = None,
    ) -> tuple[list[IBSCandidate], float]:
        """IBS candidates for ``wrists`` (ranked ``first_wrist``, ``first_wrist`` + 1, ...), ``ibs_per_wrist`` each,
        scored by ``score`` on the CPU workers (``propose_round_scored``), and the seconds spent scoring after the
        last sample; adds the sampling's seconds to ``last_timings["ibs_generation"]`` (``sample_wrists`` resets
        it)."""
        cfg, dev = self.cfg, self.cfg.device
        _sync(dev)
        t0 = time.perf_counter()
        m = cfg.ibs_per_wrist
        first = first_wrist * m  # the first candidate's index over all rounds: its noise seed
        T = torch.from_numpy(np.repeat(wrists.T_table_ibs(), m, axis=0))  # (K m, 4, 4) wrist by wrist
        cond = torch.from_numpy(self.condition_grids(observation, T[::m].numpy())).to(dev).repeat_interleave(m, dim=0)
        sampler = "fast" if self.ibs_sampler == "single_pass" else self.ibs_sampler  # a single-pass model: one pass
        cloud = np.asarray(observation.points_table, dtype=np.float64)
        eye = observation.camera_centre_table

        def candidate(j: int) -> IBSCandidate:
            # one candidate at a time, each with its own noise stream: on the CPU a batch of 5 cost ~30 % more than
            # 5 single passes (measured, 1 thread), and a candidate's IBS does not depend on how many were asked for
            x0 = self.ibs.sample(
                cond[j : j + 1],
                sampler=sampler,
                steps=cfg.ibs_steps,
                generator=torch.Generator(device=dev).manual_seed(self._seed("ibs", first + j)),
                occupancy_budget=cfg.ibs_occupancy_budget,
                start_t=cfg.ibs_template_start_t if sampler == "template" else None,
            )
            (ibs,) = self.ibs.to_sparse_ibs(x0, T[j : j + 1])
            ibs.scene = observation.source or None
            return IBSCandidate(ibs, cloud, "observed", wrist_index=first_wrist + j // m, viewpoint=eye)

        n = len(cond)
        threads = torch.get_num_threads()
        workers = min(n, threads if cfg.ibs_workers is None else cfg.ibs_workers)
        ranking_s = 0.0
        if workers > 1 and torch.device(dev).type == "cpu":
            with torch_threads(max(1, threads // workers)), ThreadPoolExecutor(workers) as pool:
                made = [pool.submit(candidate, j) for j in range(n)]
                if score is None:
                    out = [f.result() for f in made]
                    t_made = time.perf_counter()
                else:  # each score queued as its candidate is made: behind the samples not yet started
                    which = {f: j for j, f in enumerate(made)}
                    scored = {which[f]: pool.submit(score, f.result()) for f in as_completed(made)}
                    t_made = time.perf_counter()
                    out = [scored[j].result() for j in range(n)]
                    ranking_s = time.perf_counter() - t_made
        else:
            out = [candidate(j) for j in range(n)]
            _sync(dev)  # a GPU's samples are done only when it says so
            t_made = time.perf_counter()
        self.last_timings["ibs_generation"] = self.last_timings.get("ibs_generation", 0.0) + t_made - t0
        return out, ranking_s


__all__ = [
    "IBS_SAMPLERS",
    "TIMING_KEYS",
    "WRIST_SAMPLERS",
    "LearnedStage1",
    "LearnedStage1Config",
    "LearnedWristSamples",
]
