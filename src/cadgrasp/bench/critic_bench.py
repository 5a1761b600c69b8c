"""``cadgrasp bench critic DATA --model RUN``: the grasp critic on held-out simulated attempts.

On the attempts of the hold-out scenes (``--split``, default the folder's ``splits/object_disjoint.json``: objects
the critic never trained on), per IBS source:

- how well it separates strict successes from failures: ROC AUC, Brier score, expected calibration error (10
  equal-width bins) and the base rate;
- what it buys when it chooses: per IBS (the k particles stage 2 made of it), the strict / protocol success of the
  particle with the lowest final energy (stage 2's own rule), of the critic's most likely one, of a random particle
  (the mean) and of the best of the k (an oracle: at least one particle passes).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cadgrasp.bench.model_metrics import calibration, roc_auc
from cadgrasp.critic.model import GraspCritic
from cadgrasp.errors import CadGraspError
from cadgrasp.models.loading import load_pretrained
from cadgrasp.training.critic_task import AttemptArrays, attempt_scenes, holdout_scenes, load_attempt_arrays

DEFAULT_SPLIT = "splits/object_disjoint.json"
MS_PER_CANDIDATE_BAR = 20.0
"""The critic's bar: at most this many milliseconds per candidate on one CPU core, batched (crop, features, network)."""


@dataclass(frozen=True)
class CriticBenchConfig:
    model: str = "default"
    """The critic: a run folder, a model folder or ``default`` (the shipped weights)."""
    split: str = DEFAULT_SPLIT
    """Hold-out file relative to the dataset folder (its ``val`` scenes are measured)."""
    sources: tuple[str, ...] = ("observed", "complete")
    batch: int = 512


def choose(group: np.ndarray, score: np.ndarray) -> np.ndarray:
    """Per group (in order of first appearance), the index of its highest-scoring member (first on ties)."""
    out = {}
    for i, (g, s) in enumerate(zip(group, score)):
        if g not in out or s > score[out[g]]:
            out[g] = i
    return np.asarray(list(out.values()), dtype=np.int64)


def selection(arrays: AttemptArrays, prob: np.ndarray, mask: np.ndarray) -> dict:
    """Success of each choice rule among the particles of every IBS (restricted to ``mask``)."""
    idx = np.flatnonzero(mask)
    g, st, pr = arrays.group[idx], arrays.strict[idx], arrays.protocol[idx]
    groups = np.unique(g)
    out = {"ibs": int(len(groups))}
    for name, score in (("energy", -arrays.energy[idx]), ("critic", prob[idx])):
        pick = choose(g, score)
        out[name] = {"strict": float(st[pick].mean()), "protocol": float(pr[pick].mean())}
    out["random"] = {
        "strict": float(np.mean([st[g == k].mean() for k in groups])),
        "protocol": float(np.mean([pr[g == k].mean() for k in groups])),
    }
    out["best_of_k"] = {
        "strict": float(np.mean([st[g == k].any() for k in groups])),
        "protocol": float(np.mean([pr[g == k].any() for k in groups])),
    }
    return out


def predict_arrays(model: GraspCritic, arrays: AttemptArrays, batch: int = 512) -> np.ndarray:
    """(N,) P(strict success) of every attempt."""
    out = []
    dev = next(model.parameters()).device
    with torch.no_grad():
        n = len(arrays.strict)
        for a in range(0, n, batch):
            x = {k: v[a : a + batch].to(dev) for k, v in arrays.features.items()}
            out.append(model.probability(x, model.read_terms(arrays.terms[a : a + batch].to(dev))).cpu().numpy())
    return np.concatenate(out)


def _time_end_to_end(model: GraspCritic, folder: Path, scene: str, device: str, repeats: int = 5) -> dict:
    """Milliseconds per candidate of ``Critic.probability`` (cloud crop, features and network) on one thread, for
    one IBS's k particles and for a batch of 5 IBS x k (what one view's stage 2 hands it), the median of ``repeats``."""
    from cadgrasp.critic.scoring import Critic
    from cadgrasp.data.layout import DatasetLayout
    from cadgrasp.formats.attempts import load_attempts
    from cadgrasp.structures import GraspSet
    from cadgrasp.threads import torch_threads

    a, _ = load_attempts(DatasetLayout(folder).attempts(scene))
    critic = Critic(model, model.config.hand, device)
    out = {}
    with torch_threads(1):
        for n in (int(a["particle"].max()) + 1, min(len(a["q"]), 5 * (int(a["particle"].max()) + 1))):
            g = GraspSet(model.config.hand, critic.features.spec.joint_names, a["T_table_wrist"][:n], a["q"][:n])
            terms = {t: a[f"term_{t}"][:n] for t in model.config.stage2_terms}
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                clouds = [critic.local_cloud(a["cloud_table"][i], a["T_table_ibs"][i, :3, 3]) for i in a["ibs"][:n]]
                critic.probability(g, clouds, a["camera_table"], terms)
                times.append(time.perf_counter() - t0)
            out[f"batch_{n}"] = 1000 * float(np.median(times)) / n
    return out


def bench_critic(folder: str | Path, config: CriticBenchConfig | None = None, device: str = "cpu") -> dict:
    """The report of the module docstring, as a JSON-able dict."""
    cfg = config or CriticBenchConfig()
    folder = Path(folder)
    model, mfolder, record = load_pretrained("grasp_critic", GraspCritic, cfg.model, "--model", device)
    val = holdout_scenes(folder, cfg.split)
    scenes = attempt_scenes(folder, tuple(val))
    if not scenes:
        raise CadGraspError(f"{folder}: none of the {len(val)} hold-out scenes of {cfg.split} has an attempts file")
    arrays = load_attempt_arrays(folder, scenes, model.config.hand, model.config.features, cfg.sources)
    t0 = time.perf_counter()
    prob = predict_arrays(model, arrays, cfg.batch)
    seconds = time.perf_counter() - t0
    end_to_end = _time_end_to_end(model, folder, scenes[0], device)
    report = {
        "config": {
            "dataset": str(folder),
            "model": str(mfolder or cfg.model),
            "split": cfg.split,
            "scenes": len(scenes),
            "attempts": int(len(prob)),
            "device": device,
            "torch_threads": torch.get_num_threads(),
        },  # fmt: skip
        "model_record": {k: record.get(k) for k in ("data", "steps", "cpu_hours") if k in record},
        "ms_per_attempt_batched": 1000 * seconds / max(1, len(prob)),
        "ms_per_candidate_end_to_end": end_to_end,
        "bars": {
            "ms_per_candidate": {
                "value": max(end_to_end.values()),
                "bar": MS_PER_CANDIDATE_BAR,
                "met": bool(max(end_to_end.values()) <= MS_PER_CANDIDATE_BAR),
            }
        },
        "sources": {},
    }
    for src in cfg.sources:
        m = arrays.source == src
        if not m.any():
            continue
        report["sources"][src] = {
            "attempts": int(m.sum()),
            "base_rate_strict": float(arrays.strict[m].mean()),
            "auc_strict": roc_auc(prob[m], arrays.strict[m]),
            "auc_energy": roc_auc(-arrays.energy[m], arrays.strict[m]),
            **calibration(prob[m], arrays.strict[m]),
            "selection": selection(arrays, prob, m),
        }
    return report
