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
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from cadgrasp.critic.features import CriticFeatures, FeatureConfig
from cadgrasp.critic.model import TERM_NAMES, CriticConfig, GraspCritic
from cadgrasp.data.attempts import load_attempts
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import CadGraspError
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
    cols: dict[str, list] = {
        k: [] for k in ("terms", "strict", "protocol", "energy", "group", "scene", "source", "reason")
    }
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
        np.concatenate(cols["group"]),
        np.concatenate(cols["scene"]),
        np.concatenate(cols["source"]),
        np.concatenate(cols["reason"]),
    )


class AttemptDataset(Dataset):
    """One sample per attempt: its features, ``terms`` (T,) and ``target`` (2,) float (strict, protocol)."""

    def __init__(self, folder: Path, hand: str, features: FeatureConfig, cfg: CriticDataConfig) -> None:
        self.scenes = attempt_scenes(folder, cfg.scenes, holdout_scenes(folder, cfg.holdout))
        if not self.scenes:
            raise CadGraspError(
                f"{folder}: no attempts to train the critic on; make them with `cadgrasp data attempts {folder}`"
            )
        self.arrays = load_attempt_arrays(folder, self.scenes, hand, features, cfg.sources)
        self.target = torch.as_tensor(np.stack([self.arrays.strict, self.arrays.protocol], 1), dtype=torch.float32)

    def __len__(self) -> int:
        return len(self.target)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        out = {k: v[i] for k, v in self.arrays.features.items()}
        out["terms"] = self.arrays.terms[i]
        out["target"] = self.target[i]
        return out


class CriticTask:
    """The ``critic`` training task (:class:`cadgrasp.training.TrainTask`)."""

    name = "critic"
    presets: dict[str, tuple[CriticConfig, CriticDataConfig, TrainPreset]] = {
        "ci": (
            CriticConfig(width=16, embed=4, features=FeatureConfig(hand_points=64, cloud_points=64)),
            CriticDataConfig(),
            replace(CI, batch_size=8),
        ),
        "cpu": (
            CriticConfig(),
            CriticDataConfig(holdout="splits/object_disjoint.json"),
            replace(CPU, steps=3000, batch_size=128, lr=1e-3, warmup_steps=100, checkpoint_every=500),
        ),
        "gpu": (
            CriticConfig(),
            CriticDataConfig(holdout="splits/object_disjoint.json"),
            replace(GPU, steps=6000, batch_size=256, lr=1e-3, num_workers=0),
        ),
    }

    def __init__(self) -> None:
        self._hand_cfg: CriticConfig | None = None

    def build_model(self, model_config: CriticConfig) -> GraspCritic:
        self._hand_cfg = model_config
        return GraspCritic(model_config)

    def build_dataset(
        self, data_dir: Path, dataset_config: CriticDataConfig, split_scenes: tuple[str, ...] | None
    ) -> AttemptDataset:
        if split_scenes is not None:
            dataset_config = replace(dataset_config, scenes=tuple(split_scenes))
        mc = self._hand_cfg or CriticConfig()
        self._protocol_weight = dataset_config.protocol_weight
        return AttemptDataset(Path(data_dir), mc.hand, mc.features, dataset_config)

    def collate(self, items: list[dict]) -> dict[str, torch.Tensor]:
        return {k: torch.stack([it[k] for it in items]) for k in items[0]}

    def loss(self, model: GraspCritic, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        idx = [TERM_NAMES.index(t) for t in model.config.stage2_terms]
        terms = batch["terms"][:, idx] if idx else None
        logits = model(batch["hand"], batch["cloud"], batch["cloud_mask"], batch["glob"], terms)
        y = batch["target"]
        bce = torch.nn.functional.binary_cross_entropy_with_logits
        strict = bce(logits[:, 0], y[:, 0])
        protocol = bce(logits[:, 1], y[:, 1])
        w = getattr(self, "_protocol_weight", 0.5)
        acc = ((logits[:, 0] > 0).float() == y[:, 0]).float().mean()
        return {"loss": strict + w * protocol, "bce_strict": strict, "bce_protocol": protocol, "acc_strict": acc}


TASK = CriticTask()
