"""Job manifests (``cadgrasp.job`` v1) and resolved job configs (``cadgrasp.job_config`` v1); see docs/formats.md.

A config is a (nested) dataclass. Its canonical form is the JSON of ``dataclasses.asdict`` with sorted keys
and no whitespace; the config hash is the sha256 of the canonical form of ``{"job", "job_version",
"config"}``, so a change of any field, of a nested default or of the job's code version changes the hash.
"""

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

from cadgrasp import configs
from cadgrasp.errors import CadGraspError, FormatError
from cadgrasp.formats._io import atomic_write_json, check_format, read_json, require

MANIFEST_FORMAT = "cadgrasp.job"
CONFIG_FORMAT = "cadgrasp.job_config"
VERSION = 1


def config_to_dict(config: Any) -> dict:
    """JSON-ready dict of a config dataclass (``cadgrasp.configs.config_to_dict``: tuples become lists)."""
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise FormatError(f"a job config must be a dataclass instance, got {type(config).__name__}")
    return configs.config_to_dict(config)


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def config_sha256(job: str, job_version: int, config: Any) -> str:
    body = {"job": job, "job_version": job_version, "config": config_to_dict(config)}
    return hashlib.sha256(canonical_json(body).encode()).hexdigest()


def config_from_dict(cls: type, data: Any, where: str = "config") -> Any:
    """Rebuild a config dataclass from its dict through ``cadgrasp.configs.config_from_dict`` (nested
    dataclasses, tuples, type checks, ``__post_init__``); a stored config it rejects is a :class:`FormatError`
    of the file."""
    try:
        return configs.config_from_dict(cls, data, source=where)
    except CadGraspError as exc:
        if isinstance(exc, FormatError):
            raise
        raise FormatError(f"{exc}; was it written by another version? rerun the job with --overwrite") from exc


def config_diff(old: Any, new: Any, prefix: str = "") -> list[str]:
    """Dotted names of the fields that differ between two config dicts."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            out += config_diff(old.get(k), new.get(k), f"{prefix}{k}.")
        return out
    return [] if old == new else [prefix.rstrip(".") or "(config)"]


# config.json ------------------------------------------------------------------------------------------
def save_job_config(path: Path, job: str, job_version: int, config: Any) -> None:
    cls = type(config)
    atomic_write_json(
        path,
        {
            "format": CONFIG_FORMAT,
            "version": VERSION,
            "job": job,
            "job_version": job_version,
            "config_type": f"{cls.__module__}.{cls.__qualname__}",
            "config_sha256": config_sha256(job, job_version, config),
            "config": config_to_dict(config),
        },
    )


def load_job_config(path: Path, cls: type) -> Any:
    """The config dataclass ``cls`` stored in a ``config.json``."""
    obj = read_json(path, "job config")
    check_format(obj, CONFIG_FORMAT, (VERSION,), str(path))
    return config_from_dict(cls, require(obj, "config", str(path)), f"{path}: config")


# manifest.json ----------------------------------------------------------------------------------------
def new_manifest(job: str, job_version: int, config: Any, written_by: str) -> dict:
    return {
        "format": MANIFEST_FORMAT,
        "version": VERSION,
        "job": job,
        "job_version": job_version,
        "config_sha256": config_sha256(job, job_version, config),
        "config": config_to_dict(config),
        "written_by": written_by,
        "scenes": {},
        "summary": {},
    }


def load_job_manifest(path: Path, job: str) -> dict:
    """A job manifest, checked for format, job name and the fields the runner needs."""
    obj = read_json(path, "job manifest")
    if obj.get("format") in ("cadgrasp.scene_set", "cadgrasp.grasp_dataset"):
        raise FormatError(
            f"{path} is a manifest of an older cadgrasp ({obj['format']}); migrate the folder with "
            f"`python -m cadgrasp.data.migrate {path.parent if job == 'generate' else path.parent.parent}`"
        )
    check_format(obj, MANIFEST_FORMAT, (VERSION,), str(path))
    if obj.get("job") != job:
        raise FormatError(f"{path}: a manifest of job {obj.get('job')!r}, expected {job!r}; is the folder mixed up?")
    for key, typ in (("config_sha256", str), ("config", dict), ("scenes", dict), ("job_version", int)):
        if not isinstance(require(obj, key, str(path)), typ):
            raise FormatError(f"{path}: field {key!r} must be a {typ.__name__}")
    for name, entry in obj["scenes"].items():
        if not (isinstance(entry, dict) and entry.get("status") == "done"):
            raise FormatError(f"{path}: scene {name!r} entry must be an object with status 'done'")
        for key in ("inputs", "outputs"):
            if not isinstance(entry.get(key), dict):
                raise FormatError(f"{path}: scene {name!r} needs an {key!r} object of path -> sha256")
    return obj


def save_job_manifest(path: Path, manifest: dict) -> None:
    atomic_write_json(path, manifest)
