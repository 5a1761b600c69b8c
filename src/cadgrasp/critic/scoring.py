"""The critic at inference: P(strict success) of grasps from the observed cloud, batched.

``Critic("default", "leap").probability(grasps, clouds, cameras, terms)`` loads the model once (a run folder, a model
folder or ``default``) and scores any number of grasps: each with the observed points near it (table frame; the
pipeline crops them from the camera's cloud around the grasp point, ``critic.features.crop_cloud``) and where the
camera was. Only the observation enters, never the complete scene.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from cadgrasp.critic.features import CriticFeatures, crop_cloud
from cadgrasp.critic.model import GraspCritic
from cadgrasp.errors import InputError
from cadgrasp.models.loading import load_pretrained
from cadgrasp.structures import GraspSet


class Critic:
    """A loaded critic and its feature builder for one hand."""

    def __init__(self, model: str | Path | GraspCritic, hand: str, device: str = "cpu") -> None:
        self.model, self.folder, self.record = load_pretrained("grasp_critic", GraspCritic, model, "critic", device)
        if self.model.config.hand != hand:
            raise InputError(
                f"the critic {self.folder or model} judges {self.model.config.hand} grasps, not {hand}; train one for "
                f"{hand} (`cadgrasp data attempts DATA --hand {hand}`, then `cadgrasp train critic DATA`) or run "
                "without the critic (--critic none)"
            )
        self.features = CriticFeatures(hand, self.model.config.features, device)
        self.device = device

    def local_cloud(self, points_table: np.ndarray, centre: np.ndarray, seed: int = 0) -> np.ndarray:
        """(n, 3) the observed points the critic reads around a grasp point ``centre`` (3,) [m] (table frame)."""
        return crop_cloud(points_table, centre, self.model.config.features, seed)

    @torch.no_grad()
    def probability(
        self,
        grasps: GraspSet,
        clouds: list[np.ndarray],
        cameras: np.ndarray | None = None,
        terms: dict[str, np.ndarray] | None = None,
        batch: int = 256,
    ) -> np.ndarray:
        """(G,) P(strict success) of each grasp; ``clouds`` G arrays (n_g, 3) [m] (table frame, near each grasp),
        ``cameras`` (3,) or (G, 3) [m] or None, ``terms`` stage 2's final energy terms (each (G,)) when the model
        reads them."""
        G = len(grasps)
        if len(clouds) != G:
            raise InputError(f"Critic.probability: {len(clouds)} clouds for {G} grasps; give one per grasp")
        names = self.model.config.stage2_terms
        if names and (terms is None or any(n not in terms for n in names)):
            raise InputError(f"this critic reads stage 2's terms {names}; pass them (RankedGrasps.terms)")
        cams = None if cameras is None else np.broadcast_to(np.asarray(cameras, np.float64).reshape(-1, 3), (G, 3))
        out = []
        for a in range(0, G, batch):
            sl = slice(a, min(G, a + batch))
            x = self.features(
                grasps.T_table_wrist[sl],
                grasps.q[sl],
                clouds[sl],
                None if cams is None else cams[sl],
                lines_of_sight=self.model.config.points,  # a critic without point encoders never reads them
            )
            t = None
            if names:
                t = torch.as_tensor(np.stack([terms[n][sl] for n in names], 1), dtype=torch.float32, device=self.device)
            out.append(self.model.probability(x, t).cpu().numpy())
        return np.concatenate(out) if out else np.zeros(0)
