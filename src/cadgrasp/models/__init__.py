"""Stage-1 learned models (scene network, wrist-pose diffusion, IBS occupancy diffusion) and their save/load.

Every model is a :class:`PretrainedModel`: built from its typed config, saved as ``model.safetensors`` +
``config.json`` and loaded by one ``from_pretrained`` (``PretrainedModel.from_pretrained(path)`` builds
whatever kind the folder holds). Default weights shipped with the package: :func:`load_default`.
"""

from cadgrasp.models.pretrained import (
    KIND_MODULES,
    MissingWeightsError,
    PretrainedModel,
    convert_pretrained,
    default_weights_dir,
    has_default,
    load_default,
    model_class,
    read_model_config,
)

__all__ = [
    "KIND_MODULES",
    "MissingWeightsError",
    "PretrainedModel",
    "convert_pretrained",
    "default_weights_dir",
    "has_default",
    "load_default",
    "model_class",
    "read_model_config",
]
