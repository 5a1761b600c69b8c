"""Model folders: save/load round trip (fp32, fp16, bf16 storage), checksum, format, version and kind errors."""

import json
from dataclasses import dataclass

import pytest
import torch
from torch import nn

from cadgrasp.errors import ConfigError, FormatError, InputError, UnknownNameError
from cadgrasp.models import MissingWeightsError, PretrainedModel, default_weights_dir, load_default
from cadgrasp.models.pretrained import convert_pretrained, state_dicts_equal


@dataclass(frozen=True)
class ToyConfig:
    width: int = 16
    """Hidden units."""
    out: int = 2
    """Outputs."""

    def __post_init__(self) -> None:
        if self.width < 1:
            raise ConfigError("ToyConfig", "width", self.width, "must be >= 1")


class ToyNet(PretrainedModel):
    kind = "test_toy_net"
    config_class = ToyConfig

    def __init__(self, config: ToyConfig) -> None:
        super().__init__(config)
        self.net = nn.Sequential(nn.Linear(3, config.width), nn.ReLU(), nn.Linear(config.width, config.out))
        self.norm = nn.BatchNorm1d(config.out)  # int64 buffer (num_batches_tracked) must survive fp16 storage

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, 3) -> (B, out)
        return self.norm(self.net(x))


class OtherNet(PretrainedModel):
    kind = "test_other_net"
    config_class = ToyConfig

    def __init__(self, config: ToyConfig) -> None:
        super().__init__(config)
        self.lin = nn.Linear(3, config.out)


def _trained_toy(seed: int = 0) -> ToyNet:
    torch.manual_seed(seed)
    m = ToyNet(ToyConfig(width=8))
    m.train()
    m(torch.randn(32, 3))  # moves the BatchNorm statistics off their init
    return m.eval()


def test_round_trip_fp32_is_bit_identical(tmp_path):
    m = _trained_toy()
    x = torch.randn(5, 3)
    out = m.save_pretrained(tmp_path / "run", extra={"steps": 3, "note": "toy"})
    meta = json.loads((out / "config.json").read_text())
    assert meta["format"] == "cadgrasp.model" and meta["version"] == 1 and meta["kind"] == "test_toy_net"
    assert meta["config"] == {"width": 8, "out": 2} and meta["dtype"] == "float32"
    assert meta["extra"] == {"steps": 3, "note": "toy"} and len(meta["sha256"]) == 64
    back = ToyNet.from_pretrained(out)
    assert isinstance(back, ToyNet) and not back.training and back.config == ToyConfig(width=8)
    assert state_dicts_equal(m.state_dict(), back.state_dict())
    assert torch.equal(m(x), back(x))
    # Equal weights, equal bytes (and checksum): safetensors' metadata map has no fixed order, so it holds one key.
    for i in range(8):
        m.save_pretrained(tmp_path / f"again{i}", extra={"steps": 3, "note": "toy"})
        assert (tmp_path / f"again{i}" / "model.safetensors").read_bytes() == (out / "model.safetensors").read_bytes()
    # The base class dispatches on the folder's kind; a path to config.json works too.
    assert isinstance(PretrainedModel.from_pretrained(out / "config.json"), ToyNet)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_round_trip_half_storage_loads_fp32_with_identical_outputs(tmp_path, dtype):
    m = _trained_toy()
    m.save_pretrained(tmp_path, dtype=dtype)
    from safetensors import safe_open

    with safe_open(tmp_path / "model.safetensors", "pt") as f:
        assert f.get_tensor("net.0.weight").dtype == dtype
        assert f.get_tensor("norm.num_batches_tracked").dtype == torch.int64
    back = ToyNet.from_pretrained(tmp_path)
    assert all(p.dtype == torch.float32 for p in back.parameters())
    assert back.norm.num_batches_tracked.dtype == torch.int64 and back.norm.num_batches_tracked.item() == 1
    # The reference: the same model with its weights rounded to the storage dtype, in fp32.
    ref = _trained_toy()
    with torch.no_grad():
        for t in list(ref.parameters()) + [ref.norm.running_mean, ref.norm.running_var]:
            t.copy_(t.to(dtype).float())
    x = torch.randn(7, 3)
    assert torch.equal(back(x), ref(x))
    assert not torch.equal(back(x), m(x))  # the rounding did happen: fp16 is not fp32 storage


def test_corrupt_weights_fail_the_checksum(tmp_path):
    _trained_toy().save_pretrained(tmp_path)
    f = tmp_path / "model.safetensors"
    data = bytearray(f.read_bytes())
    data[-3] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(FormatError, match=r"model\.safetensors.*sha256.*corrupt.*re-download or retrain"):
        ToyNet.from_pretrained(tmp_path)


def test_wrong_sha_in_config_is_refused(tmp_path):
    _trained_toy().save_pretrained(tmp_path)
    cfg = tmp_path / "config.json"
    meta = json.loads(cfg.read_text())
    meta["sha256"] = "0" * 64
    cfg.write_text(json.dumps(meta))
    with pytest.raises(FormatError, match="does not match config.json"):
        ToyNet.from_pretrained(tmp_path)


def test_garbage_safetensors_with_matching_sha_is_a_format_error(tmp_path):
    import hashlib

    _trained_toy().save_pretrained(tmp_path)
    (tmp_path / "model.safetensors").write_bytes(b"not a safetensors file at all")
    cfg = tmp_path / "config.json"
    meta = json.loads(cfg.read_text())
    meta["sha256"] = hashlib.sha256(b"not a safetensors file at all").hexdigest()
    cfg.write_text(json.dumps(meta))
    with pytest.raises(FormatError, match="not a readable safetensors file"):
        ToyNet.from_pretrained(tmp_path)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("version", 2, "newer than this cadgrasp reads.*upgrade cadgrasp"),
        ("version", 0, "retrain or re-download"),
        ("model_version", 7, "model version 7.*retrain"),
        ("format", "something.else", "not a cadgrasp model folder"),
        ("kind", "no_such_kind", "kind 'no_such_kind' is not known.*retrain or re-download"),
        ("config", {"width": 8, "out": 2, "depth": 3}, "depth.*not a field.*another version.*retrain"),
        ("config", {"width": 0, "out": 2}, "width.*must be >= 1.*retrain"),
    ],
)
def test_other_versions_and_bad_fields_are_named(tmp_path, field, value, message):
    _trained_toy().save_pretrained(tmp_path)
    cfg = tmp_path / "config.json"
    meta = json.loads(cfg.read_text())
    meta[field] = value
    cfg.write_text(json.dumps(meta))
    with pytest.raises(FormatError, match=message) as info:
        PretrainedModel.from_pretrained(tmp_path)
    assert str(cfg) in str(info.value)


def test_other_kind_is_refused_naming_the_right_class(tmp_path):
    OtherNet(ToyConfig()).save_pretrained(tmp_path)
    with pytest.raises(FormatError, match="holds a test_other_net model, not a test_toy_net.*OtherNet.from_pretrained"):
        ToyNet.from_pretrained(tmp_path)


def test_weights_that_do_not_fit_the_config_are_refused(tmp_path):
    _trained_toy().save_pretrained(tmp_path)
    cfg = tmp_path / "config.json"
    meta = json.loads(cfg.read_text())
    meta["config"]["width"] = 4  # valid config, but the stored tensors are 8 wide
    cfg.write_text(json.dumps(meta))
    with pytest.raises(FormatError, match="do not fit.*other shape: net.0.bias"):
        ToyNet.from_pretrained(tmp_path)


def test_missing_files_and_folders(tmp_path):
    with pytest.raises(FormatError, match="no such model folder"):
        ToyNet.from_pretrained(tmp_path / "nowhere")
    with pytest.raises(FormatError, match="config.json: missing"):
        ToyNet.from_pretrained(tmp_path)
    _trained_toy().save_pretrained(tmp_path)
    (tmp_path / "model.safetensors").unlink()
    with pytest.raises(FormatError, match="model.safetensors: missing"):
        ToyNet.from_pretrained(tmp_path)
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(FormatError, match="not valid JSON"):
        ToyNet.from_pretrained(tmp_path)


def test_fp16_overflow_and_bad_extra_are_refused(tmp_path):
    m = _trained_toy()
    with pytest.raises(InputError, match="extra is not plain JSON"):
        m.save_pretrained(tmp_path, extra={"x": object()})
    with torch.no_grad():
        m.net[0].weight[0, 0] = 1e6
    with pytest.raises(InputError, match="overflows float16.*float32 or torch.bfloat16"):
        m.save_pretrained(tmp_path, dtype=torch.float16)
    with pytest.raises(ConfigError, match="dtype"):
        m.save_pretrained(tmp_path, dtype=torch.int8)


def test_registry_refuses_a_second_class_for_a_kind_and_a_wrong_config():
    with pytest.raises(ConfigError, match="already registered by .*ToyNet"):

        class Impostor(PretrainedModel):  # noqa: F841 - defining it is the test
            kind = "test_toy_net"
            config_class = ToyConfig

    with pytest.raises(InputError, match="takes a ToyConfig"):
        ToyNet({"width": 3})


def test_default_weights(tmp_path):
    assert default_weights_dir("scene_net").parts[-3:] == ("models", "weights", "scene_net")
    with pytest.raises(MissingWeightsError, match="no default weights for test_toy_net.*cadgrasp train"):
        load_default("test_toy_net")
    with pytest.raises(MissingWeightsError, match="no default weights for test_toy_net"):
        ToyNet.from_pretrained("default")
    with pytest.raises(UnknownNameError, match="unknown model kind 'nope'.*scene_net"):
        load_default("nope")


def test_convert_to_fp16_for_shipping_keeps_extra_and_records_the_source(tmp_path):
    m = _trained_toy()
    m.save_pretrained(tmp_path / "run", extra={"steps": 9})
    src_sha = json.loads((tmp_path / "run" / "config.json").read_text())["sha256"]
    convert_pretrained(tmp_path / "run", tmp_path / "ship", extra={"card": "MODEL_CARD.md"})
    meta = json.loads((tmp_path / "ship" / "config.json").read_text())
    assert meta["dtype"] == "float16" and meta["extra"] == {
        "steps": 9,
        "converted_from_sha256": src_sha,
        "card": "MODEL_CARD.md",
    }
    back = ToyNet.from_pretrained(tmp_path / "ship")
    x = torch.randn(4, 3)
    assert torch.allclose(back(x), m(x), atol=1e-2) and back.net[0].weight.dtype == torch.float32


def test_one_loader_resolves_folders_files_and_records(tmp_path):
    from cadgrasp.models.loading import model_folder, recorded_scene_folder, trained_points
    from cadgrasp.models.pretrained import MissingWeightsError, default_weights_dir

    assert model_folder("default", "ibs", "ibs_diffusion") == default_weights_dir("ibs_diffusion")
    (tmp_path / "config.json").write_text("{}")
    assert model_folder(tmp_path / "config.json", "ibs") == tmp_path  # a file inside names its folder
    with pytest.raises(MissingWeightsError, match="wrist='/nowhere'"):
        model_folder("/nowhere", "wrist")
    assert trained_points({"data": {"n_points": 5000}}, None, 20_000) == 5000
    assert trained_points({"data": {"n_points": 5000}}, 123, 20_000) == 123  # given wins
    assert trained_points({}, None, 20_000) == 20_000
    assert recorded_scene_folder({"data": {"scene_weights": "scene_net"}}) == default_weights_dir("scene_net")
    assert recorded_scene_folder({"data": {"random_scene": {}}}) is None
