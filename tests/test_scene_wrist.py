"""The joint scene-network + wrist-diffusion model and its training task (models/scene_wrist.py,
training/scene_wrist_task.py): the loss is the two losses' sum and reaches the backbone, the ``ci`` preset
trains end to end, and the exported halves load as the ordinary pair."""

from dataclasses import replace

import pytest
import torch

from cadgrasp.configs import config_from_dict
from cadgrasp.errors import ConfigError
from cadgrasp.models.scene_net import SceneNet, SceneNetConfig
from cadgrasp.models.scene_wrist import SceneWristConfig, SceneWristModel
from cadgrasp.models.wrist_diffusion import WristDiffusion, WristDiffusionConfig
from cadgrasp.training.scene_wrist_task import SceneWristTask


def _batch(task, box_root, data_cfg):
    ds = task.build_dataset(box_root, data_cfg, None)
    return task.collate([ds.sample(i) for i in range(len(ds))])


def test_loss_is_scene_plus_wrist_and_the_wrist_loss_trains_the_backbone(box_root):
    task = SceneWristTask()
    model_cfg, data_cfg, _ = task.presets["ci"]
    torch.manual_seed(0)
    model = task.build_model(model_cfg)
    batch = _batch(task, box_root, data_cfg)
    assert batch["grasp_valid"].any() and batch["has_graspness"].shape == (batch["points"].shape[0],)
    torch.manual_seed(5)
    out = task.loss(model, batch)
    # by hand: the scene network's loss plus the wrist loss on the features at the seeds, same noise
    s_out = model.scene(batch["points"], batch["pixel_index"], batch["image_hw"][0])
    ref_scene = model.scene.loss(s_out, batch["objectness"], batch["graspness"], batch["has_graspness"])["loss"]
    v = batch["grasp_valid"]
    f = torch.stack([s_out.features[b, batch["seed_index"][b]] for b in range(v.shape[0])])[v]
    torch.manual_seed(5)
    ref_wrist = model.wrist.loss(
        f, batch["seed_point"][v], batch["R_camera_ibs"][v], batch["t_camera_wrist"][v], batch["joints"][v]
    )["loss"]
    assert torch.allclose(out["loss"], ref_scene + ref_wrist, rtol=1e-5)
    # the wrist term puts gradient into the backbone (the point of training them together)
    model.zero_grad()
    out["loss"].backward()
    g_full = {n: p.grad.clone() for n, p in model.scene.backbone.named_parameters()}
    assert all(p.grad is not None for p in model.wrist.parameters())
    model.zero_grad()
    s_out = model.scene(batch["points"], batch["pixel_index"], batch["image_hw"][0])
    model.scene.loss(s_out, batch["objectness"], batch["graspness"], batch["has_graspness"])["loss"].backward()
    diff = max((g_full[n] - p.grad).abs().max().item() for n, p in model.scene.backbone.named_parameters())
    assert diff > 1e-6, "the wrist loss does not reach the scene backbone"
    # no valid grasp: the scene part still trains, the wrist part is zero
    batch["grasp_valid"][:] = False
    out = task.loss(model, batch)
    assert out["diffusion"].item() == 0.0 and torch.allclose(out["loss"], out["loss_scene"])


def test_ci_preset_trains_and_exports_a_loadable_pair(box_root, tmp_path):
    from cadgrasp.training.trainer import train
    from cadgrasp.training.wrist_task import WristDataConfig, load_scene_net

    task = SceneWristTask()
    summary = train(task, box_root, "ci", tmp_path / "run")
    assert summary["steps"] == 6
    joint = SceneWristModel.from_pretrained(tmp_path / "run")
    scene = SceneNet.from_pretrained(tmp_path / "run" / "scene_net")
    wrist = WristDiffusion.from_pretrained(tmp_path / "run" / "wrist_diffusion")
    for half, loaded in ((joint.scene, scene), (joint.wrist, wrist)):
        ref = half.state_dict()
        assert all(torch.equal(ref[k], v) for k, v in loaded.state_dict().items())
    # the wrist half records the exported scene network as its feature source, as every loader reads it
    from cadgrasp.models.pretrained import read_model_config

    data = read_model_config(tmp_path / "run" / "wrist_diffusion")["extra"]["data"]
    net = load_scene_net(config_from_dict(WristDataConfig, data))
    assert all(torch.equal(scene.state_dict()[k], v) for k, v in net.state_dict().items())


def test_init_scene_and_config_checks(box_root, tmp_path):
    task = SceneWristTask()
    model_cfg, data_cfg, _ = task.presets["ci"]
    torch.manual_seed(1)
    donor = SceneNet(model_cfg.scene)
    donor.save_pretrained(tmp_path / "donor")
    model = task.build_model(model_cfg)
    task.build_dataset(box_root, replace(data_cfg, init_scene=str(tmp_path / "donor")), None)
    assert all(torch.equal(donor.state_dict()[k], v) for k, v in model.scene.state_dict().items())
    # a donor with the objectness height head (as the shipped network) gives its backbone and heads
    SceneNet(replace(model_cfg.scene, height_head=True)).save_pretrained(tmp_path / "with_head")
    head = SceneNet.from_pretrained(tmp_path / "with_head")
    task.build_dataset(box_root, replace(data_cfg, init_scene=str(tmp_path / "with_head")), None)
    assert all(torch.equal(head.state_dict()[k], v) for k, v in model.scene.state_dict().items())
    SceneNet(replace(model_cfg.scene, width=8)).save_pretrained(tmp_path / "other")
    task.build_model(model_cfg)
    with pytest.raises(ConfigError, match="another config"):
        task.build_dataset(box_root, replace(data_cfg, init_scene=str(tmp_path / "other")), None)
    with pytest.raises(ConfigError, match="scene.feature_dim"):
        SceneWristConfig(SceneNetConfig(width=4, depth=2, feature_dim=8), WristDiffusionConfig(feature_dim=16))
