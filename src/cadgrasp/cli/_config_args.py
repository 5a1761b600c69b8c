"""argparse flags generated from config dataclasses, so the dataclasses are the only source of defaults.

``add_config_arguments(p, EvalConfig, include=["mode", "n_workers"], rename={"n_workers": "workers"})`` adds
``--mode`` and ``--workers`` with their types, choices, help (the field's attribute docstring) and the
dataclass default shown; ``config_from_args(EvalConfig, args)`` builds the instance from the flags the user
actually gave (every generated flag defaults to ``argparse.SUPPRESS``), over a preset chosen with
``--preset`` (:func:`add_preset_argument`) or over ``base``. A value that ``__post_init__`` rejects becomes a
:class:`~cadgrasp.configs.ConfigError` naming the flag.

Annotation -> flag: ``int``/``float``/``str``/``Path`` -> that type; ``bool`` -> ``--x/--no-x``;
``Literal[...]`` -> choices; ``X | None`` -> X, or ``none`` for None; ``tuple[int, int]`` -> ``640x480``,
``640,480`` or ``640 480``; ``tuple[X, ...]`` -> one or more values. Fields named ``hand`` and ``device``
are checked as a registered hand and an available torch device (one meaning per flag name).

Write the resolved config beside the outputs with :func:`cadgrasp.configs.write_config` (re-exported here).
"""

import argparse
import dataclasses
import re
import types
import typing
from collections.abc import Callable, Collection, Iterable
from pathlib import Path
from typing import Any, TypeVar

from cadgrasp.cli._common import device_name, hand_name
from cadgrasp.configs import build_config, field_docs, load_config, write_config
from cadgrasp.errors import ConfigError

__all__ = ["add_config_arguments", "add_preset_argument", "config_from_args", "load_config", "write_config"]

C = TypeVar("C")

_FIELDS = "_config_fields"  # namespace key: {config class: {field name: (dest, flag)}}
_PRESETS = "_config_presets"  # namespace key: {dest of a --preset flag: {name: config instance}}

# Field names with one meaning in every command: the validator their flag uses.
NAMED_TYPES: dict[str, Callable[[str], Any]] = {"hand": hand_name, "device": device_name}


def add_config_arguments(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    *,
    include: Iterable[str] | None = None,
    exclude: Iterable[str] = (),
    rename: dict[str, str] | None = None,
    prefix: str = "",
    positional: Iterable[str] = (),
    choices: dict[str, Collection[Any]] | None = None,
    types_: dict[str, Callable[[str], Any]] | None = None,
    defaults: Any = None,
    group: str | None = None,
    helps: dict[str, str] | None = None,
) -> dict[str, str]:
    """Add one flag per selected field of the dataclass ``cls``; returns ``{field name: flag}``.

    include/exclude: field names to take (default all) or leave out. rename: field name -> flag stem
    (``{"n_workers": "workers"}``). prefix: put before every flag stem (``"synth-"``). positional: fields taken
    as positional arguments. choices: allowed values of ``str`` fields that are not ``Literal``. types_: argparse
    type per field, over :data:`NAMED_TYPES`. defaults: the instance whose values the help shows (default
    ``cls()``'s, i.e. the dataclass defaults). group: title of an argument group to put the flags in.
    helps: help text of fields that have no attribute docstring (the docstring wins when there is one).
    ``parser`` may be an argument group: a group shares its parser's defaults, where the flags are registered.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    fields = [f for f in dataclasses.fields(cls) if f.init]
    names = {f.name for f in fields}
    for what, sel in (
        ("include", include or ()),
        ("exclude", exclude),
        ("rename", rename or {}),
        ("helps", helps or {}),
    ):
        unknown = sorted(set(sel) - names)
        if unknown:
            raise TypeError(f"add_config_arguments({cls.__name__}, {what}=...): no fields {unknown}")
    chosen = [f for f in fields if (include is None or f.name in set(include)) and f.name not in set(exclude)]
    rename, choices, types_, positional = rename or {}, choices or {}, types_ or {}, set(positional)
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    target = parser.add_argument_group(group) if group else parser
    added: dict[str, tuple[str, str]] = {}
    for f in chosen:
        stem = prefix + rename.get(f.name, f.name).replace("_", "-")
        dest = stem.replace("-", "_")
        default = _default_of(f, defaults)
        kw = _argument_kwargs(hints[f.name], f.name, choices.get(f.name), types_.get(f.name))
        shown = "required" if default is dataclasses.MISSING else f"default: {_show(default)}"
        doc = (docs.get(f.name) or (helps or {}).get(f.name, "")).replace("%", "%%")
        kw["help"] = f"{doc} ({shown})" if doc else f"({shown})"
        if f.name in positional:
            kw.pop("metavar", None)
            if default is not dataclasses.MISSING:
                kw["nargs"] = "?"
            target.add_argument(dest, default=argparse.SUPPRESS, metavar=stem.upper().replace("-", "_"), **kw)
            added[f.name] = (dest, stem.upper())
        else:
            required = default is dataclasses.MISSING
            target.add_argument(f"--{stem}", dest=dest, default=argparse.SUPPRESS, required=required, **kw)
            added[f.name] = (dest, f"--{stem}")
    registry = dict(parser.get_default(_FIELDS) or {})
    registry[cls] = {**registry.get(cls, {}), **added}
    parser.set_defaults(**{_FIELDS: registry})
    return {k: v[1] for k, v in added.items()}


def add_preset_argument(
    parser: argparse.ArgumentParser,
    presets: dict[str, Any],
    *,
    default: str | None = None,
    flag: str = "--preset",
    help: str | None = None,
) -> None:
    """``--preset NAME``: start from ``presets[NAME]`` (a config instance); flags the user gives override it.

    ``config_from_args(cls, args)`` uses the chosen preset when it is an instance of ``cls``. ``default``: the
    preset used without ``--preset`` (None: the dataclass defaults)."""
    if not presets:
        raise TypeError("add_preset_argument: no presets")
    if default is not None and default not in presets:
        raise TypeError(f"add_preset_argument: default {default!r} is not one of {sorted(presets)}")
    dest = flag.lstrip("-").replace("-", "_")
    text = help or "named setting set; flags given explicitly override its values"
    shown = default if default is not None else "none: the defaults shown for each flag"
    parser.add_argument(
        flag, dest=dest, choices=sorted(presets), default=default, help=f"{text} (default: {shown})".replace("%", "%%")
    )
    registry = dict(parser.get_default(_PRESETS) or {})
    registry[dest] = dict(presets)
    parser.set_defaults(**{_PRESETS: registry})


def config_from_args(cls: type[C], args: argparse.Namespace, base: C | None = None, **overrides: Any) -> C:
    """The config ``cls`` from parsed ``args``: ``base`` (or the chosen preset of this class, or the dataclass
    defaults), then the flags the user gave, then ``overrides`` (e.g. a nested config built the same way).

    Raises :class:`~cadgrasp.configs.ConfigError` (one line naming the flag) when the result is invalid."""
    fields: dict[str, tuple[str, str]] = (getattr(args, _FIELDS, None) or {}).get(cls, {})
    if base is None:
        for dest, presets in (getattr(args, _PRESETS, None) or {}).items():
            name = getattr(args, dest, None)
            if name is not None and isinstance(presets.get(name), cls):
                base = presets[name]
                break
    given = {name: getattr(args, dest) for name, (dest, _) in fields.items() if hasattr(args, dest)}
    try:
        return build_config(cls, {**given, **overrides}, base=base)
    except ConfigError as exc:
        # Name the flag the user typed (or would type) rather than the Python field.
        if exc.field in fields:
            flag = fields[exc.field][1]
            exc.args = (f"{flag} {_show(exc.value)}: {exc}" if exc.field in given else f"{flag}: {exc}",)
        raise


def _default_of(f: dataclasses.Field, instance: Any) -> Any:
    if instance is not None:
        return getattr(instance, f.name)
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _show(v: Any) -> str:
    if isinstance(v, bool):
        return "on" if v else "off"
    if isinstance(v, tuple) and len(v) == 2 and all(isinstance(x, int) for x in v):
        return f"{v[0]}x{v[1]}"
    if isinstance(v, (tuple, list)):
        return " ".join(_show(x) for x in v) or "(none)"
    if v is None:
        return "none"
    return str(v)


def _argument_kwargs(tp: Any, name: str, choices: Collection[Any] | None, override: Callable | None) -> dict:
    """add_argument keyword arguments (type, choices, nargs, action) for one annotation."""
    origin, targs = typing.get_origin(tp), typing.get_args(tp)
    optional = False
    if origin in (typing.Union, types.UnionType) and type(None) in targs:
        rest = [a for a in targs if a is not type(None)]
        if len(rest) != 1:
            raise TypeError(f"field {name}: unions other than X | None are not supported; exclude it")
        tp, optional = rest[0], True
        origin, targs = typing.get_origin(tp), typing.get_args(tp)
    if tp is bool:
        if optional:
            raise TypeError(f"field {name}: bool | None has no flag form; exclude it")
        return {"action": argparse.BooleanOptionalAction}
    if origin is typing.Literal:
        conv = _literal_type(targs)
        return {"type": _maybe_none(conv, optional), "choices": [*targs, None] if optional else list(targs)}
    if origin is tuple:
        if len(targs) == 2 and targs[1] is Ellipsis:
            item = _scalar(targs[0], name)
            return {"nargs": "+", "type": item, "action": _TupleAction, "metavar": targs[0].__name__.upper()}
        if not targs or len({*targs}) != 1:
            raise TypeError(f"field {name}: only tuple[X, X, ...] of one type is supported; exclude it")
        item = _scalar(targs[0], name)
        return {"nargs": "+", "action": _fixed_tuple_action(len(targs), item), "metavar": "x".join(["N"] * len(targs))}
    conv = override or NAMED_TYPES.get(name) or _scalar(tp, name)
    kw: dict[str, Any] = {"type": _maybe_none(conv, optional)}
    if choices is not None:
        kw["choices"] = [*choices, None] if optional else list(choices)
        kw["metavar"] = "{" + ",".join(map(str, [*choices, *(["none"] if optional else [])])) + "}"
    else:
        base = {int: "N", float: "X", str: "TEXT", Path: "PATH"}.get(tp, name.upper())
        kw["metavar"] = f"{base}|none" if optional else base
    return kw


def _scalar(tp: Any, name: str) -> Callable[[str], Any]:
    if tp in (int, float, str):
        return tp
    if tp is Path:
        return Path
    raise TypeError(f"field {name}: no flag form for {tp!r}; exclude it or build it with its own add_config_arguments")


def _literal_type(values: tuple) -> Callable[[str], Any]:
    kinds = {type(v) for v in values}
    if len(kinds) != 1 or next(iter(kinds)) not in (str, int, float):
        raise TypeError(f"Literal{list(values)}: only literals of one of str, int, float are supported")
    return next(iter(kinds))


def _maybe_none(conv: Callable[[str], Any], optional: bool) -> Callable[[str], Any]:
    if not optional:
        return conv

    def parse(s: str) -> Any:
        return None if s.lower() == "none" else conv(s)

    parse.__name__ = getattr(conv, "__name__", "value")
    return parse


class _TupleAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None) -> None:
        setattr(namespace, self.dest, tuple(values))


def _fixed_tuple_action(n: int, item: Callable[[str], Any]) -> type[argparse.Action]:
    """Action taking ``n`` values as one token (``640x480``, ``640,480``) or ``n`` tokens (``640 480``)."""

    class FixedTuple(argparse.Action):
        def __call__(self, parser, namespace, values, option_string=None) -> None:
            parts = [p for v in values for p in re.split(r"[x,]", v.lower()) if p != ""]
            try:
                out = tuple(item(p) for p in parts)
            except ValueError:
                out = ()
            if len(out) != n:
                example = "x".join(["640", "480", "3", "4"][:n])
                parser.error(f"argument {option_string}: expected {n} numbers like {example}, got {' '.join(values)!r}")
            setattr(namespace, self.dest, out)

    return FixedTuple
