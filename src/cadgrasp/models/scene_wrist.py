"""The scene network and the wrist-pose diffusion as one model, trained jointly (DexGraspNet 2.0's own layout:
official section 3 trains the backbone with the objectness, graspness, joint and diffusion losses together).

Why a joint model. Trained apart, the wrist diffusion sees features that only had to tell object from table
and graspable from not, and they carry almost nothing about how a hand should be turned there. Measured on
``data/train_small`` (6 training scenes, ``/work/diag`` probes, session of 2026-12-15): the wrist MLP trained alone
for 2,000 steps of 512 grasps on frozen features sampled rotations a median 90 deg from the nearest ground-truth
grasp at the same spot *on its training views* (0.3 % within 15 deg): it had learnt the marginal. The same data
with the backbone trained by the wrist loss too fell below that plateau within a few hundred steps.

For inference the joint model is exported as the two ordinary model folders (:meth:`SceneWristModel.export`):
a ``scene_net`` and a ``wrist_diffusion`` that records that scene network as the one its features come from,
so every loader of the pair (``cadgrasp bench models``, ``CADGrasp.from_pretrained``) works unchanged.
"""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import torch

from cadgrasp.errors import ConfigError
from cadgrasp.models.pretrained import PretrainedModel
from cadgrasp.models.scene_net import SceneNet, SceneNetConfig
from cadgrasp.models.wrist_diffusion import WristDiffusion, WristDiffusionConfig

SCENE_FOLDER = "scene_net"
"""Subfolder of a joint run holding the exported scene network."""
WRIST_FOLDER = "wrist_diffusion"
"""Subfolder of a joint run holding the exported wrist diffusion."""


@dataclass(frozen=True)
class SceneWristConfig:
    scene: SceneNetConfig = field(default_factory=SceneNetConfig)
    """The scene network (backbone + objectness / graspness heads)."""
    wrist: WristDiffusionConfig = field(default_factory=WristDiffusionConfig)
    """The wrist diffusion and joint head on the scene network's per-point features."""

    def __post_init__(self) -> None:
        if self.scene.feature_dim != self.wrist.feature_dim:
            raise ConfigError(
                "SceneWristConfig",
                "wrist.feature_dim",
                self.wrist.feature_dim,
                f"must equal scene.feature_dim ({self.scene.feature_dim}): the wrist model reads those features",
            )


class SceneWristModel(PretrainedModel):
    """``scene`` (:class:`SceneNet`) and ``wrist`` (:class:`WristDiffusion`) under one state dict."""

    kind: ClassVar[str] = "scene_wrist"
    config_class: ClassVar[type] = SceneWristConfig

    def __init__(self, config: SceneWristConfig | None = None) -> None:
        config = config or SceneWristConfig()
        super().__init__(config)
        self.scene = SceneNet(config.scene)
        self.wrist = WristDiffusion(config.wrist)

    def export(
        self,
        out: str | Path,
        scene_extra: dict[str, Any],
        wrist_extra: dict[str, Any],
        dtype: torch.dtype = torch.float32,
    ) -> tuple[Path, Path]:
        """Write ``out/scene_net`` and ``out/wrist_diffusion`` (ordinary model folders); returns their paths.

        ``wrist_extra["data"]`` is set to a wrist-task data record naming ``out/scene_net`` (absolute) as the
        scene network the wrist model's features come from."""
        out = Path(out)
        scene_dir = self.scene.save_pretrained(out / SCENE_FOLDER, dtype=dtype, extra=scene_extra)
        data = dict(wrist_extra.get("data") or {})
        data["scene_weights"] = str(scene_dir.resolve())
        data.pop("random_scene", None)
        wrist_dir = self.wrist.save_pretrained(out / WRIST_FOLDER, dtype=dtype, extra={**wrist_extra, "data": data})
        return scene_dir, wrist_dir
