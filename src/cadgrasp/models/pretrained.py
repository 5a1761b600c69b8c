"""Saving and loading the learned models: ``model.safetensors`` + ``config.json``, one ``from_pretrained``.

Every stage-1 model subclasses :class:`PretrainedModel`, names its ``kind`` and its typed config class, and
is built from that config alone (``Model(config)``). A model folder holds

- ``model.safetensors``: the state dict (no pickle), floating tensors stored in fp32, fp16 or bf16;
- ``config.json``: ``{"format": "cadgrasp.model", "version": 1, "kind", "model_version", "config",
  "dtype", "sha256", "cadgrasp_version", "extra"}``: ``config`` is the model config as
  :func:`cadgrasp.configs.config_to_dict` writes it, ``sha256`` that of the safetensors file, ``extra``
  free JSON (training steps, wall time, data...).

Loading checks, in order, the format and its version, the kind, the model version, the checksum, the config
and that the weights fit the model the config builds; each failure is a :class:`FormatError` naming the file
and the fix (retrain or re-download). Weights come back in fp32 whatever they were stored in.

``PretrainedModel.from_pretrained(path)`` (on the base class) builds whatever kind the folder holds:
subclasses register themselves by kind when their class is created (``__init_subclass__``). The default
weights shipped with the package live in ``models/weights/<kind>/`` (:func:`default_weights_dir`).
"""

import hashlib
import importlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import torch
from safetensors import SafetensorError
from safetensors.torch import load as load_safetensors_bytes
from safetensors.torch import save as save_safetensors_bytes
from torch import nn

from cadgrasp.atomic import atomic_write_bytes, atomic_write_json
from cadgrasp.configs import config_from_dict, config_to_dict
from cadgrasp.errors import CadGraspError, ConfigError, FormatError, InputError, UnknownNameError
from cadgrasp.version import __version__

MODEL_FORMAT = "cadgrasp.model"
"""The ``format`` field of a model folder's config.json."""
MODEL_FORMAT_VERSION = 1
"""The ``version`` field: the layout of the folder and of config.json (not of any one model)."""
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"

KIND_MODULES: dict[str, str] = {
    "scene_net": "cadgrasp.models.scene_net",
    "wrist_diffusion": "cadgrasp.models.wrist_diffusion",
    "ibs_diffusion": "cadgrasp.models.ibs_diffusion",
    "scene_wrist": "cadgrasp.models.scene_wrist",
    "grasp_critic": "cadgrasp.critic.model",
}
"""Kind -> the module defining it, imported on first use so that loading a folder by its kind works without
importing every model first (as ``cli.main.COMMANDS``). The model modules import this one, never the reverse
at import time."""

_DTYPES: dict[str, torch.dtype] = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}

M = TypeVar("M", bound="PretrainedModel")


class MissingWeightsError(CadGraspError):
    """No default weights of a model kind are shipped with this version of the package."""


class PretrainedModel(nn.Module):
    """Base of every learned model: built from its config alone, saved and loaded as a model folder.

    Subclasses set ``kind`` (a unique name such as ``"scene_net"``) and ``config_class`` (their frozen config
    dataclass) and call ``super().__init__(config)``; bump ``model_version`` when the same config would build
    a network whose saved weights no longer fit (renamed layers, another parameterization)."""

    kind: ClassVar[str]
    """The model's name in config.json, unique among registered models."""
    config_class: ClassVar[type]
    """The config dataclass ``__init__`` takes."""
    model_version: ClassVar[int] = 1
    """Version of this kind's architecture code; a folder saved by another version is refused."""

    _registry: ClassVar[dict[str, type["PretrainedModel"]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        kind = cls.__dict__.get("kind")
        if kind is None:  # an intermediate base class: nothing to register
            return
        if not isinstance(kind, str) or not kind or kind.strip() != kind:
            raise ConfigError(cls.__name__, "kind", kind, "must be a non-empty name without surrounding spaces")
        if "config_class" not in cls.__dict__ and not hasattr(cls, "config_class"):
            raise ConfigError(cls.__name__, "config_class", None, "set it to the model's config dataclass")
        old = PretrainedModel._registry.get(kind)
        # The same class defined again (a reloaded module) replaces itself; another class may not take the name.
        if old is not None and (old.__module__, old.__qualname__) != (cls.__module__, cls.__qualname__):
            raise ConfigError(
                cls.__name__, "kind", kind, f"already registered by {old.__module__}.{old.__qualname__}; pick another"
            )
        PretrainedModel._registry[kind] = cls

    def __init__(self, config: Any) -> None:
        super().__init__()
        cc = getattr(type(self), "config_class", None)
        if cc is not None and not isinstance(config, cc):
            raise InputError(
                f"{type(self).__name__} takes a {cc.__name__}, got {type(config).__name__}; build the config first"
            )
        self.config = config

    def adapt_init_state(self, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Another folder's weights made to fit this model before ``train --init`` loads them (here: as they are;
        a subclass may bridge a config switch, e.g. :class:`cadgrasp.models.ibs_diffusion.IBSDiffusion`)."""
        return state

    # ----------------------------------------------------------------------------------------------
    def save_pretrained(self, dir: str | Path, dtype: torch.dtype = torch.float32, extra: dict | None = None) -> Path:
        """Write ``dir/model.safetensors`` (floating tensors as ``dtype``) and ``dir/config.json``; returns ``dir``.

        Each file is written atomically, the weights first, so a folder whose writing was interrupted fails its
        checksum instead of loading mismatched weights. ``extra`` must be JSON-serializable."""
        kind = type(self).__dict__.get("kind") or getattr(type(self), "kind", None)
        if kind is None:
            raise InputError(f"{type(self).__name__} sets no kind; only registered model classes can be saved")
        names = {v: k for k, v in _DTYPES.items()}
        if dtype not in names:
            raise ConfigError("save_pretrained", "dtype", dtype, f"must be one of {list(_DTYPES.values())}")
        try:
            extra_json = json.loads(json.dumps(extra or {}, allow_nan=False))
        except (TypeError, ValueError) as exc:
            raise InputError(
                f"save_pretrained: extra is not plain JSON ({exc}); pass numbers, strings, lists"
            ) from None
        tensors = {}
        for key, t in self.state_dict().items():
            t = t.detach().cpu()
            if t.is_floating_point() and t.dtype != dtype:
                cast = t.to(dtype)
                if not torch.isfinite(cast).all() and torch.isfinite(t).all():
                    raise InputError(
                        f"save_pretrained: {key} overflows {names[dtype]} (|w| up to {t.abs().max().item():.3g}); "
                        "save with dtype=torch.float32 or torch.bfloat16"
                    )
                t = cast
            # A clone per key: safetensors refuses tensors that share storage (tied weights, views).
            tensors[key] = t.contiguous().clone()
        # One metadata key only: safetensors writes its metadata map in no fixed order, and equal weights must
        # give equal bytes (and checksums).
        data = save_safetensors_bytes(tensors, metadata={"format": "pt"})
        out = Path(dir)
        atomic_write_bytes(out / WEIGHTS_FILE, data)
        atomic_write_json(
            out / CONFIG_FILE,
            {
                "format": MODEL_FORMAT,
                "version": MODEL_FORMAT_VERSION,
                "kind": kind,
                "model_version": type(self).model_version,
                "config": config_to_dict(self.config),
                "dtype": names[dtype],
                "sha256": hashlib.sha256(data).hexdigest(),
                "cadgrasp_version": __version__,
                "extra": extra_json,
            },
        )
        return out

    @classmethod
    def from_pretrained(cls: type[M], dir_or_name: str | Path, device: str | torch.device = "cpu") -> M:
        """The model saved in folder ``dir_or_name`` (or its ``config.json``), in fp32 on ``device``, in eval mode.

        ``dir_or_name`` may also name shipped default weights: ``"default"`` on a model class, or a kind
        (``"scene_net"``). On the base class the folder's kind picks the class; on a subclass the kind must
        be that class's."""
        path = Path(dir_or_name)
        if dir_or_name == "default" and cls is not PretrainedModel and not path.exists():
            return load_default(cls.kind, device)  # type: ignore[return-value]
        if is_kind_name(dir_or_name):
            model = load_default(str(dir_or_name), device)
            _check_class(cls, model.kind, default_weights_dir(str(dir_or_name)) / CONFIG_FILE)
            return model  # type: ignore[return-value]
        folder = path.parent if path.is_file() and path.name in (CONFIG_FILE, WEIGHTS_FILE) else path
        meta = read_model_config(folder)
        cfg_path = folder / CONFIG_FILE
        klass = model_class(meta["kind"], where=cfg_path)
        _check_class(cls, meta["kind"], cfg_path)
        if meta.get("model_version") != klass.model_version:
            raise FormatError(
                f"{cfg_path}: saved by {meta['kind']} model version {meta.get('model_version')!r} (cadgrasp "
                f"{meta.get('cadgrasp_version')}); this cadgrasp ({__version__}) builds version "
                f"{klass.model_version}: retrain it (`cadgrasp train`) or re-download weights for this version"
            )
        weights = folder / WEIGHTS_FILE
        if not weights.is_file():
            raise FormatError(f"{weights}: missing; the folder is incomplete: re-download or retrain the model")
        data = weights.read_bytes()
        sha = hashlib.sha256(data).hexdigest()
        if sha != meta["sha256"]:
            raise FormatError(
                f"{weights}: sha256 {sha[:12]}... does not match {cfg_path.name}'s {str(meta['sha256'])[:12]}...: "
                "the file is corrupt or was changed; re-download or retrain the model"
            )
        try:
            config = config_from_dict(klass.config_class, meta["config"], source=str(cfg_path))
        except CadGraspError as exc:
            raise FormatError(
                f"{exc}; the config does not fit this cadgrasp's {klass.config_class.__name__}: was it written by "
                f"another version (it says {meta.get('cadgrasp_version')})? retrain or re-download the model"
            ) from None
        try:
            state = load_safetensors_bytes(data)
        except (SafetensorError, ValueError, RuntimeError) as exc:
            raise FormatError(f"{weights}: not a readable safetensors file ({exc}); re-download or retrain") from None
        model = klass(config)
        own = model.state_dict()
        missing = sorted(set(own) - set(state))
        unexpected = sorted(set(state) - set(own))
        wrong = sorted(k for k in set(own) & set(state) if own[k].shape != state[k].shape)
        if missing or unexpected or wrong:
            raise FormatError(
                f"{weights}: the weights do not fit the {meta['kind']} built from {cfg_path.name} "
                f"(missing: {_few(missing)}; unexpected: {_few(unexpected)}; other shape: {_few(wrong)}); "
                "re-download or retrain the model"
            )
        # fp16/bf16 storage comes back as fp32: the model's own fp32 parameters take the values.
        model.load_state_dict({k: v.to(own[k].dtype) if v.is_floating_point() else v for k, v in state.items()})
        model.to(device)
        model.eval()
        return model  # type: ignore[return-value]


def _few(keys: list[str], n: int = 3) -> str:
    return (", ".join(keys[:n]) + (f" and {len(keys) - n} more" if len(keys) > n else "")) if keys else "none"


def _check_class(cls: type, kind: str, where: Path) -> None:
    if cls is not PretrainedModel and kind != cls.kind:  # type: ignore[attr-defined]
        other = PretrainedModel._registry.get(kind)
        how = f"{other.__name__}.from_pretrained" if other else "PretrainedModel.from_pretrained"
        raise FormatError(
            f"{where}: holds a {kind} model, not a {cls.kind} ({cls.__name__}); "  # type: ignore[attr-defined]
            f"load it with {how}, or pass the folder of a {cls.kind} model"  # type: ignore[attr-defined]
        )


def read_model_config(folder: str | Path) -> dict[str, Any]:
    """The parsed ``config.json`` of a model folder, its format, version and fields checked (weights not read)."""
    folder = Path(folder)
    path = folder / CONFIG_FILE
    if not folder.exists():
        raise FormatError(
            f"{folder}: no such model folder; pass a folder written by save_pretrained or `cadgrasp train`"
        )
    if not path.is_file():
        raise FormatError(
            f"{path}: missing; a model folder holds {WEIGHTS_FILE} + {CONFIG_FILE} as written by save_pretrained "
            "or `cadgrasp train ... --out RUN` (RUN is the folder)"
        )
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: not valid JSON ({exc}); re-download or retrain the model") from None
    if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise FormatError(f"{path}: format {got!r} is not {MODEL_FORMAT!r}; this is not a cadgrasp model folder")
    version = meta.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise FormatError(f"{path}: version {version!r} is not an integer; re-download or retrain the model")
    if version > MODEL_FORMAT_VERSION:
        raise FormatError(
            f"{path}: model format version {version} is newer than this cadgrasp reads ({MODEL_FORMAT_VERSION}; "
            f"written by cadgrasp {meta.get('cadgrasp_version')}): upgrade cadgrasp"
        )
    if version != MODEL_FORMAT_VERSION:
        raise FormatError(
            f"{path}: model format version {version} is not {MODEL_FORMAT_VERSION} (written by cadgrasp "
            f"{meta.get('cadgrasp_version')}); retrain or re-download the model for this version"
        )
    for key, types in (("kind", str), ("sha256", str), ("config", dict), ("extra", dict)):
        if not isinstance(meta.get(key), types):
            raise FormatError(f"{path}: field {key!r} is missing or not a {types.__name__}; re-download or retrain")
    return meta


def model_class(kind: str, where: Path | None = None) -> type[PretrainedModel]:
    """The registered class of ``kind``, importing its module (:data:`KIND_MODULES`) on first use."""
    if kind not in PretrainedModel._registry and kind in KIND_MODULES:
        importlib.import_module(KIND_MODULES[kind])
    klass = PretrainedModel._registry.get(kind)
    if klass is None and kind in KIND_MODULES:
        raise CadGraspError(
            f"{KIND_MODULES[kind]} defines no PretrainedModel subclass with kind {kind!r}; this install of "
            f"cadgrasp ({__version__}) cannot build {kind} models"
        )
    if klass is None:
        known = sorted(set(KIND_MODULES) | set(PretrainedModel._registry))
        if where is not None:
            raise FormatError(
                f"{where}: model kind {kind!r} is not known to this cadgrasp ({__version__}; known: "
                f"{', '.join(known)}); was it written by another version? retrain or re-download it"
            )
        raise UnknownNameError("model kind", kind, known)
    return klass


def registered_kinds() -> Mapping[str, type[PretrainedModel]]:
    """Kinds registered so far (a read-only view; kinds of :data:`KIND_MODULES` appear once imported)."""
    return dict(PretrainedModel._registry)


def default_weights_dir(kind: str | None = None) -> Path:
    """The package folder of the shipped default weights: ``cadgrasp/models/weights/<kind>/`` (the root
    without ``kind``). It may not exist: see :func:`load_default`."""
    root = Path(__file__).resolve().parent / "weights"
    return root if kind is None else root / kind


def is_kind_name(dir_or_name: str | Path) -> bool:
    """Whether ``dir_or_name`` names a kind's shipped weights (``"scene_net"``) rather than an existing folder: the
    rule of :meth:`PretrainedModel.from_pretrained`."""
    return (
        isinstance(dir_or_name, str)
        and "/" not in dir_or_name
        and not Path(dir_or_name).exists()
        and (dir_or_name in KIND_MODULES or dir_or_name in PretrainedModel._registry)
    )


def model_folder(dir_or_name: str | Path) -> Path:
    """The folder ``from_pretrained(dir_or_name)`` reads for a folder path or a kind name (not ``"default"``)."""
    return default_weights_dir(str(dir_or_name)) if is_kind_name(dir_or_name) else Path(dir_or_name)


def has_default(kind: str) -> bool:
    """Whether default weights of ``kind`` are shipped in this install (their checksum is checked on load)."""
    return (default_weights_dir(kind) / CONFIG_FILE).is_file()


def load_default(kind: str, device: str | torch.device = "cpu") -> PretrainedModel:
    """The shipped default weights of ``kind``, checksum-verified, in fp32 on ``device``.

    Raises :class:`MissingWeightsError` naming how to train them when this version ships none."""
    known = sorted(set(KIND_MODULES) | set(PretrainedModel._registry))
    if kind not in known:
        raise UnknownNameError("model kind", kind, known)
    if not has_default(kind):
        task = {"scene_net": "scene", "wrist_diffusion": "wrist", "ibs_diffusion": "ibs", "grasp_critic": "critic"}.get(
            kind, "TASK"
        )
        raise MissingWeightsError(
            f"no default weights for {kind} shipped in this version (cadgrasp {__version__}); train them with "
            f"`cadgrasp train {task} DATA --preset cpu --out RUN` and load RUN with from_pretrained"
        )
    return PretrainedModel.from_pretrained(default_weights_dir(kind), device)


def convert_pretrained(
    src: str | Path, dst: str | Path, dtype: torch.dtype = torch.float16, extra: dict | None = None
) -> Path:
    """Re-save the model folder ``src`` as ``dst`` with its floating tensors stored as ``dtype`` (fp16 for
    shipped weights), keeping its ``extra`` (updated with ``extra``) and recording the source's checksum.

    Example: ``convert_pretrained("runs/scene_cpu", default_weights_dir("scene_net"))``."""
    meta = read_model_config(src)
    model = PretrainedModel.from_pretrained(src)
    info = {**meta["extra"], "converted_from_sha256": meta["sha256"], **(extra or {})}
    return model.save_pretrained(dst, dtype=dtype, extra=info)


def state_dicts_equal(a: Mapping[str, torch.Tensor], b: Mapping[str, torch.Tensor]) -> bool:
    """Whether two state dicts hold the same keys, dtypes and bit-identical values."""
    if set(a) != set(b):
        return False
    return all(a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and torch.equal(a[k], b[k]) for k in a)
