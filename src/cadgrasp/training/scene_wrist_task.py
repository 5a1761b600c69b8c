"""Training task ``scene_wrist``: the scene network and the wrist diffusion trained together
(:class:`cadgrasp.models.scene_wrist.SceneWristModel`; why, in that module), as DexGraspNet 2.0 trains its model.

    cadgrasp train scene_wrist DATA --preset ci|cpu|gpu --out RUN

A step: the scene network runs on the batch's clouds in training mode; its objectness + graspness losses
(:meth:`SceneNet.loss`, weights 1) and the wrist loss on the features gathered at the grasps' seeds (10 x v-MSE
+ 1 x joint SmoothL1, each view's noise from its ``sample_seeds`` generator as in the ``wrist`` task) are summed,
and both networks are optimised: the official loss (reference section 3). At the end the run folder holds the
joint model and its two exported halves, ``RUN/scene_net`` and ``RUN/wrist_diffusion`` (the latter records the
former as its scene network), which ``cadgrasp bench models --scene-weights RUN/scene_net --wrist-weights
RUN/wrist_diffusion`` and ``CADGrasp.from_pretrained`` load.

Presets (model config, dataset config, training settings):

* ``ci``: the tiny scene network and denoiser of the ``scene`` and ``wrist`` ``ci`` presets, from scratch,
  2,000-point clouds, 16 grasps per view: seconds on CPU.
* ``cpu`` (the shipped default weights): the ``cpu`` scene network (width 16, 128-d features) started from the
  shipped scene weights (``data.init_scene``), the official MLP (512, 256), 20,000-point clouds, 4 views x 64
  grasps per step. A step costs about 1.0 s on one thread of this 2-core machine (scene forward + backward
  dominate), so 2,000 steps are about 35 min.
* ``gpu``: the official sizes (width 32, 512-d features, 40,000 points), from scratch, 8 views x 64 grasps,
  20,000 steps, 4 workers.
"""

from dataclasses import dataclass, field, replace
from pathlib import Path

import torch

from cadgrasp.configs import config_to_dict
from cadgrasp.data.datasets import GraspPoseConfig, GraspPoseDataset
from cadgrasp.errors import ConfigError, InputError
from cadgrasp.models.scene_net import SceneNet
from cadgrasp.models.scene_wrist import SceneWristConfig, SceneWristModel
from cadgrasp.training.presets import TrainPreset
from cadgrasp.training.scene_task import SceneTask, view_has_graspness
from cadgrasp.training.wrist_task import BATCH_KEYS as WRIST_KEYS
from cadgrasp.training.wrist_task import WristTask, collate_grasps, seed_features, wrist_loss_terms

BATCH_KEYS = (*WRIST_KEYS, "objectness", "graspness", "has_graspness")
"""What a batch holds (stacked along a new first axis), plus ``t_camera_wrist`` (B, K, 3) [m]."""


@dataclass(frozen=True)
class SceneWristDataConfig:
    grasps: GraspPoseConfig = field(default_factory=GraspPoseConfig)
    """The views, their labels, their grasps and the assignment rule (official 64 grasps per view)."""
    init_scene: str | None = None
    """Start the scene network from these weights (a model folder, or ``scene_net`` for the shipped default);
    None: from scratch (official). Its config must equal the model's ``scene`` config."""

    def __post_init__(self) -> None:
        if self.init_scene is not None and (not isinstance(self.init_scene, str) or not self.init_scene):
            raise ConfigError(
                "SceneWristDataConfig", "init_scene", self.init_scene, "must be a path, 'scene_net' or None"
            )


class SceneGraspDataset(GraspPoseDataset):
    """:class:`GraspPoseDataset` samples plus ``has_graspness`` () float32 (as the ``scene`` task's views)."""

    def sample(self, index: int, epoch: int = 0) -> dict[str, torch.Tensor]:
        out = super().sample(index, epoch)
        if self.cfg.labels:
            out["has_graspness"] = view_has_graspness(self, index)
        return out


class SceneWristTask:
    """The ``scene_wrist`` training task (:class:`cadgrasp.training.TrainTask`)."""

    name = "scene_wrist"
    sync_batchnorm = True
    """The scene network's BatchNorm normalises over the global batch under ``torchrun`` (one forward a step)."""
    presets: dict[str, tuple[SceneWristConfig, SceneWristDataConfig, TrainPreset]] = {
        name: (
            SceneWristConfig(SceneTask.presets[name][0], WristTask.presets[name][0]),
            SceneWristDataConfig(WristTask.presets[name][1].grasps, init_scene=init),
            SceneTask.presets[name][2],
        )
        for name, init in (("ci", None), ("cpu", "scene_net"), ("gpu", None))
    }
    """Each preset's networks are the ``scene`` and ``wrist`` tasks' of that name, its grasps the ``wrist``
    task's, its optimiser settings the ``scene`` task's (the scene network's forward and backward dominate)."""

    def __init__(self) -> None:
        self._model: SceneWristModel | None = None
        """The model of the last ``build_model``: ``build_dataset`` starts its scene network from
        ``init_scene`` (the trainer builds the model, then the dataset, then the optimiser)."""

    def build_model(self, model_config: SceneWristConfig) -> SceneWristModel:
        self._model = SceneWristModel(model_config)
        return self._model

    def build_dataset(
        self, data_dir: Path, dataset_config: SceneWristDataConfig, split_scenes: tuple[str, ...] | None
    ) -> SceneGraspDataset:
        g = dataset_config.grasps
        if split_scenes is not None:
            g = replace(g, cloud=replace(g.cloud, scenes=tuple(split_scenes)))
        if dataset_config.init_scene is not None and self._model is not None:
            init_scene_net(self._model, dataset_config.init_scene)
        return SceneGraspDataset(data_dir, g)

    def collate(self, items: list[dict]) -> dict[str, torch.Tensor]:
        """The ``wrist`` task's batch plus objectness (B, N), graspness (B, N) and has_graspness (B,)."""
        out = collate_grasps(items)
        for k in ("objectness", "graspness", "has_graspness"):
            if k not in items[0]:
                raise InputError(
                    f"the scene_wrist task needs labelled views ({k!r} missing): keep data.grasps.cloud.labels on"
                )
            out[k] = torch.stack([it[k] for it in items])
        return out

    def loss(self, model: SceneWristModel, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out = model.scene(batch["points"], batch["pixel_index"], batch["image_hw"][0], height=batch.get("height"))
        scene = model.scene.loss(out, batch["objectness"], batch["graspness"], batch.get("has_graspness"))
        wrist = wrist_loss_terms(model.wrist, batch, seed_features(out.features, batch))
        return {
            "loss": scene["loss"] + wrist["loss"],
            "loss_scene": scene["loss"].detach(),
            "loss_objectness": scene["loss_objectness"],
            "loss_graspness": scene["loss_graspness"],
            "acc_objectness": scene["acc_objectness"].detach(),
            "diffusion": wrist["diffusion"],
            "joint": wrist["joint"],
            "valid_grasps": wrist["valid_grasps"],
        }

    def finalize(self, model: SceneWristModel, out: Path, extra: dict) -> None:
        """Export the two halves next to the joint model (``RUN/scene_net``, ``RUN/wrist_diffusion``)."""
        data = extra.get("data") or {}
        grasps = data.get("grasps", config_to_dict(GraspPoseConfig()))
        model.export(
            out,
            scene_extra={**extra, "task": "scene", "joint_task": self.name, "data": grasps.get("cloud", {})},
            wrist_extra={**extra, "task": "wrist", "joint_task": self.name, "data": {"grasps": grasps}},
        )


HEIGHT_FIELDS = ("height_head", "height_scales_m", "height_hidden", "freeze_backbone")
"""Scene-network config fields of the objectness height head: an ``init_scene`` may differ in them."""


def init_scene_net(model: SceneWristModel, weights: str) -> None:
    """Load the scene network ``weights`` into ``model.scene`` (configs must match, the height head aside: a
    network with one, as the shipped one, gives its backbone and heads to a model without, and the other way
    round a model with one starts its head as the identity)."""
    net = SceneNet.from_pretrained(weights)
    own = model.config.scene
    if replace(net.config, **{f: getattr(own, f) for f in HEIGHT_FIELDS}) != own:
        raise ConfigError(
            "SceneWristDataConfig",
            "init_scene",
            weights,
            f"holds a scene network of another config ({net.config}) than the model's ({model.config.scene}); "
            "pass matching weights, set model.scene to their config, or data.init_scene=null to start from scratch",
        )
    model.scene.load_state_dict(model.scene.adapt_init_state(net.state_dict()))


TASK = SceneWristTask()
