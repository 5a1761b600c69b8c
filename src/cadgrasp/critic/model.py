"""The grasp critic: P(strict success) of a candidate grasp from what the camera sees (``critic.features``).

Two point encoders and a head: each hand point's features plus a learned embedding of its slot (the same hand point
in every grasp) through a shared MLP, pooled by max and mean; each cloud point near the hand through another shared
MLP, max-pooled over the valid ones; their concatenation with the global features (joints, camera direction, and
optionally stage 2's final energy terms) through an MLP to four outputs: the logits of strict and protocol success,
and the judge's grasp-pose penetration and self-penetration (in units of ``PENETRATION_SCALE_M``); all but the first
are auxiliary targets that teach the encoders what the judge checks; ``predict`` returns the first's probability.
"""

import math
from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from cadgrasp.configs import check_fields
from cadgrasp.critic.features import CLOUD_CHANNELS, HAND_CHANNELS, FeatureConfig, global_channels
from cadgrasp.errors import ConfigError
from cadgrasp.models.pretrained import PretrainedModel

PENETRATION_SCALE_M = 0.005
"""The penetration outputs are in units of 5 mm (the targets clipped at 3 units, 15 mm)."""
OUTPUTS = ("strict", "protocol", "penetration", "self_penetration")
TERM_NAMES = ("joint", "self_penetration", "self_cover", "rotation", "table", "penetration", "shortfall", "contact")
"""Stage 2's final energy terms the critic may read (``CriticConfig.stage2_terms``), in this order."""


@dataclass(frozen=True)
class CriticConfig:
    hand: str = "leap"
    """The hand whose grasps it judges (its points and joints are the inputs)."""
    num_joints: int = 16
    features: FeatureConfig = field(default_factory=FeatureConfig)
    width: int = 128
    """Channels of the point encoders' last layer and of the head."""
    embed: int = 16
    """Size of each hand point slot's learned embedding."""
    dropout: float = 0.1
    stage2_terms: tuple[str, ...] = ()
    """Stage 2's final energy terms given as inputs (log(1 + term)); () reads the observation and the grasp only."""
    points: bool = True
    """Read the hand and cloud points (the point encoders); False: the global features and the terms alone."""

    def __post_init__(self) -> None:
        check_fields(self, "int >= 1", "num_joints", "width", "embed")
        check_fields(self, "[0, 1]", "dropout")
        bad = [t for t in self.stage2_terms if t not in TERM_NAMES]
        if bad:
            raise ConfigError("CriticConfig", "stage2_terms", self.stage2_terms, f"use names of {TERM_NAMES}")


def _mlp(sizes: list[int], dropout: float = 0.0) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
            if dropout:
                layers.append(nn.Dropout(dropout))
    return nn.Sequential(*layers)


class GraspCritic(PretrainedModel):
    kind = "grasp_critic"
    config_class = CriticConfig

    def __init__(self, config: CriticConfig) -> None:
        super().__init__(config)
        c, w = config, config.width
        if c.points:
            self.slot = nn.Parameter(torch.randn(c.features.hand_points, c.embed) * 0.1)
            self.hand_enc = _mlp([HAND_CHANNELS + c.embed, 64, w])
            self.cloud_enc = _mlp([CLOUD_CHANNELS, 64, w])
        g = global_channels(c.num_joints) + len(c.stage2_terms)
        self.head = _mlp([(3 * w if c.points else 0) + g, w, 64, len(OUTPUTS)], c.dropout)

    def forward(self, hand: Tensor, cloud: Tensor, cloud_mask: Tensor, glob: Tensor, terms: Tensor | None = None):
        """Outputs (B, 4) (:data:`OUTPUTS`: two logits, two penetrations) from ``hand`` (B, M, 10), ``cloud``
        (B, P, 5), ``cloud_mask`` (B, P), ``glob`` (B, J + 4) and, when the config names stage-2 terms, ``terms``
        (B, T) (raw energies, >= 0)."""
        B = hand.shape[0]
        parts = [glob]
        if self.config.points:
            h = self.hand_enc(torch.cat([hand, self.slot.expand(B, -1, -1)], -1))  # (B, M, w)
            ch = self.cloud_enc(cloud).masked_fill(~cloud_mask[..., None], -math.inf).amax(1)  # (B, w)
            ch = torch.where(torch.isfinite(ch), ch, torch.zeros_like(ch))  # no cloud point near the hand
            parts = [h.amax(1), h.mean(1), ch, glob]
        if self.config.stage2_terms:
            if terms is None:
                raise ValueError(f"this critic reads stage 2's terms {self.config.stage2_terms}; pass terms (B, T)")
            parts.append(torch.log1p(terms.clamp(min=0)))
        return self.head(torch.cat(parts, -1))

    def read_terms(self, all_terms: Tensor) -> Tensor | None:
        """The columns of ``all_terms`` (B, len(TERM_NAMES)) this critic reads (``stage2_terms``); None: none."""
        idx = [TERM_NAMES.index(t) for t in self.config.stage2_terms]
        return all_terms[:, idx] if idx else None

    def probability(self, inputs: dict[str, Tensor], terms: Tensor | None = None) -> Tensor:
        """(B,) P(strict success)."""
        return torch.sigmoid(self(**inputs, terms=terms)[:, 0])
