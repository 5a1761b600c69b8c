"""Training task ``critic``: the grasp critic (:class:`cadgrasp.critic.model.GraspCritic`) on simulated stage-2
attempts (``cadgrasp data attempts DATA``, :mod:`cadgrasp.data.attempts`).

    cadgrasp train critic DATA --preset ci|cpu|gpu --out RUN

Each sample is one attempt: the particle's grasp and the observed cloud near it (``critic.features``), stage 2's
final energy terms, and its strict and protocol verdicts (the targets; binary cross-entropy on both logits, the
protocol one weighted ``CriticDataConfig.protocol_weight``). The scenes a hold-out file names
(``CriticDataConfig.holdout``, relative to DATA; ``splits/object_disjoint.json`` written by
``scripts/object_disjoint_split.py``: scenes whose objects no other scene holds) are left out of training, so that
``cadgrasp bench critic`` can measure the critic on objects it never saw.

The features do not depend on the weights: they are computed once when the dataset is built (~2 ms per attempt).

Presets: ``ci`` (a small network with point encoders, seconds), ``cpu`` (the shipped critic: the global features and
stage 2's eight final energy terms, no point encoders, 3,000 steps of 32 IBS; chosen on the hold-out, where the point
encoders overfit the 10,520 attempts of ``data/train``: docs/critic.md), ``gpu`` (the same, 6,000 steps of 64).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from cadgrasp.critic.features import CriticFeatures, FeatureConfig
from cadgrasp.critic.model import PENETRATION_SCALE_M, TERM_NAMES, CriticConfig, GraspCritic
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import CadGraspError
from cadgrasp.formats.attempts import load_attempts
from cadgrasp.training.presets import CI, CPU, GPU, TrainPreset

FEATURE_KEYS = ("hand", "cloud", "cloud_mask", "glob")


@dataclass(frozen=True)
class CriticDataConfig:
    """Which attempts the critic trains on."""

    sources: tuple[str, ...] = ("observed", "complete")
    """IBS sources of the attempts used (``data.attempts.SOURCES``)."""
    holdout: str | None = None
    """A JSON file (relative to the dataset folder) whose ``val`` list names scenes left out of training."""
    protocol_weight: float = 0.5
    """Weight of the protocol-success logit's loss (the strict one weighs 1)."""
    penetration_weight: float = 0.5
    """Weight of the penetration outputs' loss (smooth L1 on the judge's penetrations in 5 mm units)."""
    rank_weight: float = 1.0
    """Weight of the choice loss: per IBS whose particles both pass and fail strict mode, minus the log of the
    softmax share (over its k strict logits) of the passing ones; what the critic is for is choosing among them."""
    scenes: tuple[str, ...] = ()
    """Only these scenes (empty: every scene with an attempts file)."""


def holdout_scenes(folder: Path, holdout: str | None) -> list[str]:
    """The validation scenes of ``folder``'s hold-out file (``[]`` without one)."""
    if holdout is None:
        return []
    p = Path(folder) / holdout
    if not p.is_file():
        raise CadGraspError(
            f"{p}: no such hold-out file; write it with `python scripts/object_disjoint_split.py {folder} {p}`, or "
            "train with a preset that holds nothing out (ci)"
        )
    data = json.loads(p.read_text())
    val = data.get("val") if isinstance(data, dict) else None
    if not isinstance(val, list) or not all(isinstance(s, str) for s in val):
        raise CadGraspError(f"{p}: expected a JSON object with a 'val' list of scene names")
    return val


def attempt_scenes(folder: Path, scenes: tuple[str, ...] = (), exclude: list[str] | None = None) -> list[str]:
    """The scenes of ``folder`` with an attempts file, in name order (only ``scenes`` if given), minus ``exclude``."""
    layout = DatasetLayout(Path(folder))
    have = sorted(p.stem for p in layout.attempts_dir.glob("*.npz")) if layout.attempts_dir.is_dir() else []
    if scenes:
        have = [s for s in have if s in set(scenes)]
    drop = set(exclude or ())
    return [s for s in have if s not in drop]


@dataclass
class AttemptArrays:
    """Every attempt of some scenes: the critic's features, stage 2's terms, the verdicts and the grouping."""

    features: dict[str, torch.Tensor]
    """``FEATURE_KEYS`` -> (N, ...) as :class:`CriticFeatures` returns them."""
    terms: torch.Tensor
    """(N, len(TERM_NAMES)) stage 2's final energy terms (0 for a term the run did not have)."""
    strict: np.ndarray
    protocol: np.ndarray
    energy: np.ndarray
    """(N,) the particle's final energy (stage 2's own ranking)."""
    penetration_m: np.ndarray
    """(N,) the judge's grasp-pose penetration into the scene and (next) between the hand's links [m]."""
    self_penetration_m: np.ndarray
    group: np.ndarray
    """(N,) int: attempts of one IBS read against one source share a group (the k particles stage 2 chose from)."""
    scene: np.ndarray
    source: np.ndarray
    reason_strict: np.ndarray


def load_attempt_arrays(
    folder: Path, scenes: list[str], hand: str, features: FeatureConfig, sources: tuple[str, ...]
) -> AttemptArrays:
    """The attempts of ``scenes`` (their files in ``folder/attempts``) with the critic's features computed."""
    layout = DatasetLayout(Path(folder))
    fx = CriticFeatures(hand, features)
    feats: dict[str, list[torch.Tensor]] = {k: [] for k in FEATURE_KEYS}
    names = ("terms", "strict", "protocol", "energy", "pen", "self", "group", "scene", "source", "reason")
    cols: dict[str, list] = {k: [] for k in names}
    next_group = 0
    for s in scenes:
        a, meta = load_attempts(layout.attempts(s))
        if meta.get("hand") != hand:
            raise CadGraspError(f"{layout.attempts(s)} holds {meta.get('hand')} attempts; the critic is for {hand}")
        keep = np.isin(a["source"], list(sources))
        if not keep.any():
            continue
        idx = np.flatnonzero(keep)
        clouds = [a["cloud_table"][i][: a["cloud_count"][i]] for i in range(len(a["cloud_count"]))]
        x = fx(a["T_table_wrist"][idx], a["q"][idx], [clouds[i] for i in a["ibs"][idx]], a["camera_table"])
        for k in FEATURE_KEYS:
            feats[k].append(x[k])
        t = np.zeros((len(idx), len(TERM_NAMES)))
        for j, name in enumerate(TERM_NAMES):
            if f"term_{name}" in a:
                t[:, j] = a[f"term_{name}"][idx]
        cols["terms"].append(t)
        for k in ("strict", "protocol", "energy"):
            cols[k].append(a[k][idx])
        cols["pen"].append(a["grasp_penetration_m"][idx])
        cols["self"].append(a["self_penetration_m"][idx])
        keys = [(str(src), int(i)) for src, i in zip(a["source"][idx], a["ibs"][idx])]
        ids = {key: n for n, key in enumerate(dict.fromkeys(keys))}
        cols["group"].append(np.asarray([next_group + ids[key] for key in keys]))
        next_group += len(ids)
        cols["scene"].append(np.full(len(idx), s))
        cols["source"].append(a["source"][idx])
        cols["reason"].append(a["reason_strict"][idx])
    if not cols["strict"]:
        raise CadGraspError(f"{folder}: no attempts of sources {sources} in scenes {scenes[:5]}...")
    return AttemptArrays(
        {k: torch.cat(v) for k, v in feats.items()},
        torch.as_tensor(np.concatenate(cols["terms"]), dtype=torch.float32),
        np.concatenate(cols["strict"]).astype(bool),
        np.concatenate(cols["protocol"]).astype(bool),
        np.concatenate(cols["energy"]),
        np.concatenate(cols["pen"]),
        np.concatenate(cols["self"]),
        np.concatenate(cols["group"]),
        np.concatenate(cols["scene"]),
        np.concatenate(cols["source"]),
        np.concatenate(cols["reason"]),
    )


class AttemptDataset(Dataset):
    """One sample per IBS and source: its k attempts' features (k, ...), ``terms`` (k, T) and ``target`` (k, 4)
    float (:data:`cadgrasp.critic.model.OUTPUTS`), so that a batch holds whole groups for the choice loss."""

    def __init__(self, folder: Path, hand: str, features: FeatureConfig, cfg: CriticDataConfig) -> None:
        self.scenes = attempt_scenes(folder, cfg.scenes, holdout_scenes(folder, cfg.holdout))
        if not self.scenes:
            raise CadGraspError(
                f"{folder}: no attempts to train the critic on; make them with `cadgrasp data attempts {folder}`"
            )
        self.arrays = a = load_attempt_arrays(folder, self.scenes, hand, features, cfg.sources)
        pen = np.clip(np.stack([a.penetration_m, a.self_penetration_m], 1) / PENETRATION_SCALE_M, 0, 3)
        self.target = torch.as_tensor(
            np.concatenate([np.stack([a.strict, a.protocol], 1), pen], 1), dtype=torch.float32
        )
        order = np.argsort(a.group, kind="stable")
        sizes = np.bincount(a.group)
        if len(set(sizes[sizes > 0])) != 1:
            raise CadGraspError(f"{folder}: the attempts' IBS have different particle counts {sorted(set(sizes))}")
        self.rows = torch.as_tensor(order.reshape(-1, int(sizes.max())))  # (groups, k) attempt indices

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        r = self.rows[i]
        out = {k: v[r] for k, v in self.arrays.features.items()}
        out["terms"] = self.arrays.terms[r]
        out["target"] = self.target[r]
        return out


class CriticTask:
    """The ``critic`` training task (:class:`cadgrasp.training.TrainTask`)."""

    name = "critic"
    presets: dict[str, tuple[CriticConfig, CriticDataConfig, TrainPreset]] = {
        "ci": (
            CriticConfig(width=16, embed=4, features=FeatureConfig(hand_points=64, cloud_points=64)),
            CriticDataConfig(),
            replace(CI, batch_size=2),
        ),
        "cpu": (
            CriticConfig(points=False, stage2_terms=TERM_NAMES),
            CriticDataConfig(holdout="splits/object_disjoint.json"),
            replace(CPU, steps=3000, batch_size=32, lr=1e-3, warmup_steps=100, checkpoint_every=500),
        ),
        "gpu": (
            CriticConfig(points=False, stage2_terms=TERM_NAMES),
            CriticDataConfig(holdout="splits/object_disjoint.json"),
            replace(GPU, steps=6000, batch_size=64, lr=1e-3, num_workers=0),
        ),
    }

    def __init__(self) -> None:
        # the trainer builds the model, then the dataset, then calls loss: the dataset reads the model's hand and
        # features, the loss the dataset config's weights
        self._model_cfg = CriticConfig()
        self._data_cfg = CriticDataConfig()

    def build_model(self, model_config: CriticConfig) -> GraspCritic:
        self._model_cfg = model_config
        return GraspCritic(model_config)

    def build_dataset(
        self, data_dir: Path, dataset_config: CriticDataConfig, split_scenes: tuple[str, ...] | None
    ) -> AttemptDataset:
        if split_scenes is not None:
            dataset_config = replace(dataset_config, scenes=tuple(split_scenes))
        self._data_cfg = dataset_config
        mc = self._model_cfg
        return AttemptDataset(Path(data_dir), mc.hand, mc.features, dataset_config)

    def collate(self, items: list[dict]) -> dict[str, torch.Tensor]:
        return {k: torch.stack([it[k] for it in items]) for k in items[0]}

    def loss(self, model: GraspCritic, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Binary cross-entropy of both logits over every attempt, plus the choice loss within each IBS."""
        B, k = batch["target"].shape[:2]
        flat = {key: batch[key].flatten(0, 1) for key in (*FEATURE_KEYS, "terms", "target")}
        logits = model(flat["hand"], flat["cloud"], flat["cloud_mask"], flat["glob"], model.read_terms(flat["terms"]))
        y = flat["target"]
        bce = torch.nn.functional.binary_cross_entropy_with_logits
        strict = bce(logits[:, 0], y[:, 0])
        protocol = bce(logits[:, 1], y[:, 1])
        pen = torch.nn.functional.smooth_l1_loss(logits[:, 2:], y[:, 2:])
        ls = logits[:, 0].reshape(B, k).log_softmax(1)
        ok = y[:, 0].reshape(B, k) > 0.5
        mixed = ok.any(1) & ~ok.all(1)
        if mixed.any():
            choice = -torch.logsumexp(ls.masked_fill(~ok, -torch.inf), 1)[mixed].mean()
        else:
            choice = logits.sum() * 0.0
        d = self._data_cfg
        acc = ((logits[:, 0] > 0).float() == y[:, 0]).float().mean()
        return {
            "loss": strict + d.protocol_weight * protocol + d.rank_weight * choice + d.penetration_weight * pen,
            "bce_strict": strict,
            "bce_protocol": protocol,
            "penetration": pen,
            "choice": choice,
            "acc_strict": acc,
        }


TASK = CriticTask()
