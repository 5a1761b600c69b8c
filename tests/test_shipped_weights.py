"""The default stage-1 weights shipped in the package load offline, checksum-verified, and run."""

import json

import pytest
import torch

from cadgrasp.models.pretrained import PretrainedModel, default_weights_dir, load_default, read_model_config

KINDS = ("scene_net", "wrist_diffusion", "ibs_diffusion")


@pytest.mark.parametrize("kind", KINDS)
def test_shipped_weights_load_with_their_card(kind):
    model = load_default(kind)
    assert isinstance(model, PretrainedModel) and model.kind == kind
    folder = default_weights_dir(kind)
    meta = read_model_config(folder)
    assert meta["dtype"] == "float16"  # shipped as fp16 (issue 13: at most 30 MB in all)
    card = (folder / "MODEL_CARD.md").read_text()
    assert meta["sha256"][:12] in card or meta["sha256"] in card
    assert all(p.dtype == torch.float32 for p in model.parameters())  # loaded back to fp32


def test_shipped_weights_fit_the_size_budget():
    total = sum(p.stat().st_size for k in KINDS for p in default_weights_dir(k).iterdir())
    assert total <= 30 * 2**20


def test_a_corrupted_shipped_copy_is_refused(tmp_path):
    import shutil

    from cadgrasp.errors import FormatError

    dst = tmp_path / "scene_net"
    shutil.copytree(default_weights_dir("scene_net"), dst)
    raw = bytearray((dst / "model.safetensors").read_bytes())
    raw[-1] ^= 0xFF
    (dst / "model.safetensors").write_bytes(bytes(raw))
    with pytest.raises(FormatError, match="sha256|checksum"):
        PretrainedModel.from_pretrained(dst)


def test_the_shipped_wrist_model_names_the_shipped_scene_network():
    extra = read_model_config(default_weights_dir("wrist_diffusion"))["extra"]
    assert extra["data"]["scene_weights"] == "scene_net"
    wrist = load_default("wrist_diffusion")
    scene = load_default("scene_net")
    assert scene.feature_dim == wrist.config.feature_dim
    assert json.dumps(extra)  # plain JSON
