"""Config dataclasses on disk: attribute docstrings, JSON round trip, a stable hash.

Every job writes the config it actually ran with (after presets and flags) beside its outputs, as plain JSON
from :func:`dataclasses.asdict`, and reads it back only through the dataclass (:func:`config_from_dict`), so
``__post_init__`` validates a reloaded config exactly as a new one. Nothing here evaluates strings.

Base layer: imports only the standard library and :mod:`cadgrasp.errors`, so every layer (data jobs, the CLI)
can use it.
"""

import ast
import dataclasses
import functools
import hashlib
import inspect
import json
import math
import numbers
import os
import textwrap
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from cadgrasp.atomic import atomic_write_json
from cadgrasp.errors import CadGraspError, ConfigError, FormatError

C = TypeVar("C")


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstring of each field of a dataclass (the string literal right under the field),
    whitespace folded to one paragraph; ``field.metadata["help"]`` where a field has no docstring. Base classes
    are searched too (a subclass's docstring wins)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError, SyntaxError):  # no source (built in a REPL, frozen app): metadata only
            continue
        body = next((n.body for n in ast.walk(tree) if isinstance(n, ast.ClassDef)), [])
        for node, nxt in zip(body, body[1:]):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    for f in dataclasses.fields(cls):
        if f.name not in docs and "help" in f.metadata:
            docs[f.name] = " ".join(str(f.metadata["help"]).split())
    return docs


LEGACY = "legacy"
"""``field(metadata={LEGACY: value})``: a field added after configs were written and hashed, whose ``value``
is the behaviour before it existed. :func:`config_to_dict` leaves the field out while it holds that value, and
:func:`config_from_dict` reads a dict without it as that value, so every config written before keeps its meaning
and its hash (a dataset made then still resumes), while the field's default may be new behaviour."""


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """Plain JSON-able dict of a config dataclass (nested dataclasses become dicts, tuples lists, paths str;
    a field at its :data:`LEGACY` value is left out)."""
    if not dataclasses.is_dataclass(cfg) or isinstance(cfg, type):
        raise TypeError(f"config_to_dict: expected a config dataclass instance, got {type(cfg).__name__}")
    return _plain(_asdict(cfg))


def _asdict(v: Any) -> Any:
    """:func:`dataclasses.asdict` that skips fields at their :data:`LEGACY` value."""
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        out = {}
        for f in dataclasses.fields(v):
            x = getattr(v, f.name)
            if LEGACY in f.metadata and x == f.metadata[LEGACY] and type(x) is type(f.metadata[LEGACY]):
                continue
            out[f.name] = _asdict(x)
        return out
    if isinstance(v, dict):
        return {k: _asdict(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return type(v)(_asdict(x) for x in v)
    return v


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    return v


def config_hash(cfg: Any) -> str:
    """sha256 of the canonical JSON of a config (sorted keys): equal configs, equal hashes, across runs."""
    data = config_to_dict(cfg) if dataclasses.is_dataclass(cfg) else _plain(cfg)
    return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def write_json_atomic(path: str | os.PathLike, obj: Any) -> Path:
    """Write JSON atomically (``cadgrasp.atomic``): readers never see half a file; returns the path."""
    path = Path(path)
    atomic_write_json(path, obj)
    return path


def write_config(path: str | os.PathLike, cfg: Any) -> Path:
    """Write the resolved config ``cfg`` (a dataclass instance) to ``path`` as JSON, atomically; returns the path.

    Read it back with :func:`load_config` and the same class."""
    return write_json_atomic(path, config_to_dict(cfg))


def load_config(path: str | os.PathLike, cls: type[C]) -> C:
    """Reload a config written by :func:`write_config` through ``cls`` (so it is validated again)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FormatError(f"{path}: no such config file; it is written by the job that made this folder") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: not valid JSON ({exc}); delete it and rerun the job") from None
    return config_from_dict(cls, data, source=str(path))


def config_from_dict(cls: type[C], data: Any, *, source: str | None = None) -> C:
    """Build ``cls`` from a plain dict (as :func:`config_to_dict` writes it): nested dataclasses and tuples
    are rebuilt from their annotations. A file that is not an object raises :class:`FormatError`; an unknown
    key, a wrong-typed value or a value ``__post_init__`` rejects raises :class:`ConfigError` naming the field."""
    owner = f"{source}: {cls.__name__}" if source else cls.__name__
    if not isinstance(data, dict):
        raise FormatError(f"{owner} must be a JSON object, got {type(data).__name__}; rewrite it with write_config")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for k in data:
        if k not in fields:
            raise ConfigError(owner, str(k), data[k], f"not a field; valid fields: {', '.join(fields)}")
    hints = typing.get_type_hints(cls)
    kwargs = {k: _from_plain(hints.get(k, Any), v, owner, k) for k, v in data.items()}
    for name, f in fields.items():  # written before the field existed (or at its legacy value): that behaviour
        if name not in kwargs and LEGACY in f.metadata:
            kwargs[name] = f.metadata[LEGACY]
    return build_config(cls, kwargs, source=source)


def build_config(cls: type[C], kwargs: dict[str, Any], *, source: str | None = None, base: C | None = None) -> C:
    """``cls(**kwargs)`` (or ``dataclasses.replace(base, **kwargs)``), turning a missing required field or a
    plain ValueError of ``__post_init__`` into :class:`ConfigError`."""
    owner = f"{source}: {cls.__name__}" if source else cls.__name__
    try:
        return dataclasses.replace(base, **kwargs) if base is not None else cls(**kwargs)
    except CadGraspError as exc:
        if source and not str(exc).startswith(source):  # say which file held the rejected value
            exc.args = (f"{source}: {exc}",)
        raise
    except ValueError as exc:  # a config not yet converted to ConfigError: name the first field it mentions
        named = [f.name for f in dataclasses.fields(cls) if f.name in str(exc)] or ["?"]
        raise ConfigError(owner, named[0], kwargs.get(named[0]), str(exc)) from None
    except TypeError as exc:
        missing = [f.name for f in dataclasses.fields(cls) if f.init and f.name in str(exc) and f.name not in kwargs]
        if "required" in str(exc) and missing:
            raise ConfigError(owner, missing[0], None, "required: give a value") from None
        raise


def _from_plain(tp: Any, v: Any, owner: str, field: str) -> Any:
    """The value ``v`` read from JSON as annotation ``tp`` (tuples rebuilt), or ConfigError naming the field."""

    def bad(allowed: str) -> ConfigError:
        return ConfigError(owner, field, v, allowed)

    origin, targs = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return v
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in targs:
            return None
        rest = [a for a in targs if a is not type(None)]
        return _from_plain(rest[0], v, owner, field) if len(rest) == 1 else v
    if dataclasses.is_dataclass(tp):
        return config_from_dict(tp, v, source=f"{owner}.{field}")
    if origin is typing.Literal:
        if v not in targs:
            raise bad(f"must be one of {list(targs)}")
        return v
    if origin in (tuple, list):
        if not isinstance(v, (list, tuple)):
            raise bad("must be a list")
        if origin is list or (len(targs) == 2 and targs[1] is Ellipsis):
            out = [_from_plain(targs[0], x, owner, field) for x in v] if targs else list(v)
            return out if origin is list else tuple(out)
        if targs and len(v) != len(targs):
            raise bad(f"must have {len(targs)} entries")
        return tuple(_from_plain(t, x, owner, field) for t, x in zip(targs, v)) if targs else tuple(v)
    if tp is bool and not isinstance(v, bool):
        raise bad("must be true or false")
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise bad("must be a number")
        return float(v)
    if tp is int and (isinstance(v, bool) or not isinstance(v, int)):
        raise bad("must be an integer")
    if tp is str and not isinstance(v, str):
        raise bad("must be a string")
    if tp is Path:
        if not isinstance(v, str):
            raise bad("must be a path string")
        return Path(v)
    return v


def _is_int(v: Any) -> bool:  # NumPy's integers register as numbers.Integral, its floats as numbers.Real
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _finite(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


CHECKS: dict[str, tuple[typing.Callable[[Any], bool], str]] = {
    "int >= 0": (lambda v: _is_int(v) and v >= 0, "must be an integer >= 0"),
    "int >= 1": (lambda v: _is_int(v) and v >= 1, "must be an integer >= 1"),
    "finite": (_finite, "must be finite"),
    ">= 0": (lambda v: _finite(v) and v >= 0, "must be finite and >= 0"),
    "> 0": (lambda v: _finite(v) and v > 0, "must be finite and > 0"),
    "[0, 1]": (lambda v: _finite(v) and 0 <= v <= 1, "must be in [0, 1]"),
    "(0, 1)": (lambda v: _finite(v) and 0 < v < 1, "must be in (0, 1)"),
}
"""The shared config checks: rule name -> (test, what the error says is allowed)."""


def check_fields(cfg: Any, rule: str, *names: str, unit: str = "") -> None:
    """Raise ``ConfigError`` for the first field of ``cfg`` in ``names`` that breaks ``rule`` (a :data:`CHECKS`
    name), naming the dataclass, the field, its value and the rule (with ``unit``, e.g. ``[m]``). The small shared
    validator of the configs' ``__post_init__``: ``check_fields(self, ">= 0", "margin_m", "weight")``."""
    test, allowed = CHECKS[rule]
    for name in names:
        v = getattr(cfg, name)
        if not test(v):
            raise ConfigError(type(cfg).__name__, name, v, f"{allowed} {unit}".rstrip())
