"""The one pretrained-model loader: a model of a kind from a run / weights folder, ``"default"`` or an instance, with
its training record, and the scene network a wrist model records it was trained on.

Stage 1 (``stage1.learned.LearnedStage1.from_pretrained``) and the offline benchmark (``bench models``) both load
through here, so a folder means the same model, with the same errors, everywhere.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from cadgrasp.errors import InputError
from cadgrasp.models.inputs import frozen_scene_net
from cadgrasp.models.pretrained import MissingWeightsError, default_weights_dir, load_default, read_model_config

RECORDED = "recorded"
"""``scene=`` value: the scene network the wrist model records it was trained on."""


def model_folder(spec: str | Path, arg: str, kind: str | None = None) -> Path:
    """The weights folder ``spec`` names: ``default`` (the shipped weights of ``kind``), a folder, or its
    ``config.json`` / ``model.safetensors``; ``MissingWeightsError`` naming ``arg`` when there is none."""
    if isinstance(spec, str) and spec == "default":
        if kind is None:
            raise InputError(f"{arg}='default' needs the model kind")
        return default_weights_dir(kind)
    folder = Path(spec)
    if folder.is_file() and folder.name in ("config.json", "model.safetensors"):
        folder = folder.parent
    if not folder.exists():
        raise MissingWeightsError(
            f"{arg}={str(spec)!r}: no such model folder; pass a `cadgrasp train` run folder, a folder written by "
            "save_pretrained, or 'default' for the shipped weights"
        )
    return folder


def load_pretrained(
    kind: str, cls: type, spec: str | Path | Any, arg: str, device: str
) -> tuple[Any, Path | None, dict]:
    """A model of ``kind`` (class ``cls``) from a folder, ``default`` or an instance, on ``device`` in eval mode; its
    folder (None for an instance) and its training record (config.json ``extra``; empty for an instance). Missing
    shipped weights raise ``MissingWeightsError`` naming how to train them; another kind, corrupt or mismatched
    weights are refused by ``from_pretrained``."""
    if isinstance(spec, cls):
        return spec.to(device).eval(), None, {}
    if isinstance(spec, str) and spec == "default":
        model = load_default(kind, device)
        folder = default_weights_dir(kind)
    else:
        folder = model_folder(spec, arg, kind)
        model = cls.from_pretrained(folder, device)
    return model, folder, dict(read_model_config(folder)["extra"])


def trained_points(record: dict, given: int | None, default: int) -> int:
    """``given``, else ``n_points`` of a model's training record (config.json ``extra``), else ``default``: the cloud
    size a model was trained with, which it should see at inference."""
    if given is not None:
        return given
    data = record.get("data")
    n = data.get("n_points") if isinstance(data, dict) else None
    return n if isinstance(n, int) and not isinstance(n, bool) and n > 0 else default


def recorded_scene_folder(record: dict) -> Path | None:
    """The scene-network folder a wrist model's training record names (None: none, or a random one)."""
    data = record.get("data")
    sw = data.get("scene_weights") if isinstance(data, dict) else None
    if not isinstance(sw, str):
        return None
    return default_weights_dir("scene_net") if sw in ("scene_net", "default") else Path(sw)


def recorded_scene_net(record: dict, device: str) -> tuple[torch.nn.Module, dict]:
    """The scene network (and its record) a wrist model's training record names: a folder, the shipped one, or the
    randomly initialised one of a ``ci`` run."""
    from cadgrasp.configs import config_from_dict
    from cadgrasp.models.scene_net import SceneNet, SceneNetConfig

    data = record.get("data")
    if not isinstance(data, dict) or (data.get("scene_weights") is None) == (data.get("random_scene") is None):
        raise InputError(
            f"scene='{RECORDED}': the wrist model records no scene network it was trained on; pass scene=FOLDER"
        )
    folder = recorded_scene_folder(record)
    if folder is not None:
        s, _, rec = load_pretrained("scene_net", SceneNet, folder, "scene (recorded by the wrist model)", device)
        return s, rec
    random = data.get("random_scene")
    if random is not None:
        random = config_from_dict(SceneNetConfig, random, source="the wrist model's training record")
    net = frozen_scene_net(data.get("scene_weights"), random, int(data.get("random_scene_seed", 0)))
    return net.to(device), {}
