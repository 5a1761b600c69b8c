"""Seed points of a view from the scene network's outputs: DexGraspNet 2.0's inference rule (official section 3,
``GraspnessSample.sample`` with ``cate=False``).

1. Graspness is overwritten with log(1e-3) on points predicted as non-object (objectness argmax = 0), and on
   ``edge`` points when the caller passes them. The official edge mask is Canny on the depth image dilated by
   5 px; the network's input here is the sampled cloud, not the depth image, so computing that mask is the
   caller's business and without it the edge rule is skipped.
2. Candidates: graspness > log(1e-2); when there are none, the points with graspness >= the value at rank
   int(0.005 N) of the descending sort (the top 0.5 %, ties included).
3. With more than ``n_seeds`` candidates, farthest-point sampling of ``n_seeds`` of them from a random start;
   otherwise ``n_seeds`` uniform draws among them with replacement.

Every random choice comes from ``numpy.random.default_rng(seed)``: the same outputs and seed give the same seeds.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from cadgrasp.errors import InputError
from cadgrasp.geometry.sampling import farthest_point_indices
from cadgrasp.models.scene_net import SceneNetOutput

LOG_FLOOR = math.log(1e-3)
"""Graspness of points that cannot be seeds (log of the official eps)."""
LOG_CANDIDATE = math.log(1e-2)
"""Candidate threshold on the predicted log graspness (official)."""
TOP_FRACTION = 0.005
"""Fallback: the top 0.5 % of points when no point passes the threshold (official ``ratio``)."""


def inference_graspness(out: SceneNetOutput, edge: torch.Tensor | None = None) -> torch.Tensor:
    """(N,) log graspness of one view with the official overwrites (non-object, and ``edge`` (N,) bool if given);
    also the graspness term of the wrist score (score = log p + 5 graspness at the seed)."""
    g, logits = out.graspness, out.objectness_logits
    if g.ndim != 1 or logits.shape != (*g.shape, 2):
        raise InputError(
            f"pass the outputs of one view (graspness (N,), objectness_logits (N, 2)); got {tuple(g.shape)} and "
            f"{tuple(logits.shape)}: use out.for_view(b)"
        )
    floor = torch.full_like(g, LOG_FLOOR)
    g = torch.where(logits.argmax(dim=-1) == 1, g, floor)
    if edge is not None:
        if edge.shape != g.shape:
            raise InputError(f"edge must be (N,) = {tuple(g.shape)} bool, got {tuple(edge.shape)}")
        g = torch.where(edge.bool(), floor, g)
    return g


def candidate_mask(graspness: torch.Tensor) -> torch.Tensor:
    """(N,) bool candidates from the overwritten log graspness (N,): above log(1e-2), else the top 0.5 %."""
    cand = graspness > LOG_CANDIDATE
    if not bool(cand.any()):
        k = int(graspness.shape[0] * TOP_FRACTION)
        threshold = graspness.sort(descending=True).values[k]
        cand = graspness >= threshold
    return cand


def select_seeds(
    points: torch.Tensor,
    out: SceneNetOutput,
    n_seeds: int = 1024,
    seed: int = 0,
    edge: torch.Tensor | None = None,
) -> torch.Tensor:
    """Seed indices (n_seeds,) int64 into ``points`` (N, 3) [m] of one view (outputs ``out.for_view(b)``), by the
    official rule (module docstring); on the device of ``points``."""
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"points must be (N, 3) [m] of one view, got {tuple(points.shape)}")
    if isinstance(n_seeds, bool) or not isinstance(n_seeds, int) or n_seeds < 1:
        raise InputError(f"n_seeds must be an integer >= 1, got {n_seeds!r}")
    g = inference_graspness(out, edge)
    if g.shape[0] != points.shape[0]:
        raise InputError(f"points has {points.shape[0]} rows but the outputs have {g.shape[0]}; pass the same view")
    idx = candidate_mask(g).nonzero().reshape(-1).cpu().numpy()
    rng = np.random.default_rng(seed)
    if len(idx) <= n_seeds:
        pick = idx[rng.integers(len(idx), size=n_seeds)]
    else:
        cloud = points.detach().cpu().numpy()[idx]
        pick = idx[farthest_point_indices(cloud, n_seeds, int(rng.integers(len(idx))))]
    return torch.as_tensor(pick, dtype=torch.int64, device=points.device)
