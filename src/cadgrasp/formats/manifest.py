"""Job manifests (``cadgrasp.job`` v1) and resolved job configs (``cadgrasp.job_config`` v1); see docs/formats.md.

A config is a (nested) dataclass. Its canonical form is the JSON of ``dataclasses.asdict`` with sorted keys
and no whitespace; the config hash is the sha256 of the canonical form of ``{"job", "job_version",
"config"}``, so a change of any field, of a nested default or of the job's code version changes the hash.
"""

import dataclasses
import hashlib
import json
import types
import typing
from pathlib import Path
from typing import Any

from cadgrasp.errors import FormatError
from cadgrasp.formats._io import atomic_write_json, check_format, read_json, require

MANIFEST_FORMAT = "cadgrasp.job"
CONFIG_FORMAT = "cadgrasp.job_config"
VERSION = 1


def config_to_dict(config: Any) -> dict:
    """JSON-ready dict of a config dataclass (tuples become lists)."""
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise FormatError(f"a job config must be a dataclass instance, got {type(config).__name__}")
    return json.loads(json.dumps(dataclasses.asdict(config)))


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def config_sha256(job: str, job_version: int, config: Any) -> str:
    body = {"job": job, "job_version": job_version, "config": config_to_dict(config)}
    return hashlib.sha256(canonical_json(body).encode()).hexdigest()


def config_from_dict(cls: type, data: Any, where: str = "config") -> Any:
    """Rebuild a config dataclass from its dict; unknown or mistyped fields raise :class:`FormatError`."""
    if not isinstance(data, dict):
        raise FormatError(f"{where}: expected an object for {cls.__name__}, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise FormatError(f"{where}: unknown fields {unknown} for {cls.__name__}; was it written by another version?")
    kwargs = {k: _value(hints[k], v, f"{where}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise FormatError(f"{where}: invalid {cls.__name__} ({exc})") from exc


def _value(tp: Any, v: Any, where: str) -> Any:
    if dataclasses.is_dataclass(tp):
        return config_from_dict(tp, v, where)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            if v is None and arg is type(None):
                return None
            if dataclasses.is_dataclass(arg) and isinstance(v, dict):
                return config_from_dict(arg, v, where)
        return v
    if origin is tuple and isinstance(v, list):
        args = typing.get_args(tp)
        inner = args[0] if args and (len(args) == 2 and args[1] is Ellipsis) else None
        return tuple(_value(inner, x, where) if inner is not None else x for x in v)
    return v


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
