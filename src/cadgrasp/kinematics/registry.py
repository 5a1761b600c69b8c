"""The hand registry: built-in hands (LEAP, Allegro), any hand registered with :func:`register_hand`, and
hands that installed packages advertise as Python entry points of group ``cadgrasp.hands``.

An entry point names either a zero-argument callable returning a :class:`HandSpec` (registered under the
spec's name) or a module that calls :func:`register_hand` when imported. Entry points are loaded once,
lazily: on the first :func:`list_hands`, or on :func:`get_hand` of a name not registered yet, so that
``import cadgrasp`` stays fast and a broken plug-in only hurts when a hand is looked up.
"""

import types
from collections.abc import Callable
from importlib.metadata import EntryPoint, entry_points

from cadgrasp.errors import CadGraspError, UnknownNameError
from cadgrasp.kinematics.hands import allegro, leap
from cadgrasp.kinematics.spec import HandSpec

DEFAULT_HAND = "leap"
"""The hand every command and config uses unless told otherwise (the one the shipped weights and datasets are
made for)."""
ENTRY_POINT_GROUP = "cadgrasp.hands"

_REGISTRY: dict[str, Callable[[], HandSpec]] = {}
_CACHE: dict[str, HandSpec] = {}
_ENTRY_POINTS_LOADED = False
_FROM_ENTRY_POINT: dict[str, str] = {}
"""Hand name -> the entry point that registered it (a reload may replace only its own hands)."""


def register_hand(name: str, factory: Callable[[], HandSpec], overwrite: bool = False) -> None:
    """Make ``get_hand(name)`` return ``factory()`` (built lazily, once)."""
    if name in _REGISTRY and not overwrite:
        raise CadGraspError(f"hand {name!r} is already registered; pass overwrite=True to replace it")
    _REGISTRY[name] = factory
    _CACHE.pop(name, None)


def _load_entry_point(ep: EntryPoint) -> None:
    where = f"entry point {ep.name!r} = {ep.value!r} (group {ENTRY_POINT_GROUP!r}, package {_dist(ep)})"
    try:
        obj = ep.load()
    except Exception as exc:  # a plug-in's import error is its own; name the plug-in and the fix
        raise CadGraspError(f"{where} cannot be imported ({type(exc).__name__}: {exc}); fix or uninstall it") from exc
    if isinstance(obj, types.ModuleType):
        return  # the module registered its hands on import
    if not callable(obj):
        raise CadGraspError(f"{where} is neither a module nor a callable returning a HandSpec")
    try:
        spec = obj()
    except Exception as exc:
        raise CadGraspError(f"{where} failed to build its hand ({type(exc).__name__}: {exc})") from exc
    if not isinstance(spec, HandSpec):
        raise CadGraspError(f"{where} returned {type(spec).__name__}, expected a HandSpec")
    if spec.name in _REGISTRY and _FROM_ENTRY_POINT.get(spec.name) != ep.value:
        raise CadGraspError(f"{where} registers hand {spec.name!r}, which is already registered; rename it")
    register_hand(spec.name, lambda s=spec: s, overwrite=True)
    _FROM_ENTRY_POINT[spec.name] = ep.value


def _dist(ep: EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    return f"{dist.name} {dist.version}" if dist is not None else "unknown"


def load_entry_points(force: bool = False) -> None:
    """Register the hands of every ``cadgrasp.hands`` entry point (once; ``force`` reloads)."""
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED and not force:
        return
    _ENTRY_POINTS_LOADED = True  # set first: a failing plug-in is reported once, not on every lookup
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        _load_entry_point(ep)


def list_hands() -> list[str]:
    load_entry_points()
    return sorted(_REGISTRY)


def get_hand(name: str | HandSpec) -> HandSpec:
    """The spec of a registered hand; raises UnknownNameError listing the registered ones."""
    if isinstance(name, HandSpec):
        return name
    if name not in _REGISTRY:
        load_entry_points()
    if name not in _REGISTRY:
        raise UnknownNameError("hand", name, sorted(_REGISTRY))
    if name not in _CACHE:
        spec = _REGISTRY[name]()
        if spec.name != name:
            raise CadGraspError(f"hand factory registered as {name!r} built a spec named {spec.name!r}")
        _CACHE[name] = spec
    return _CACHE[name]


register_hand("leap", leap.make_spec)
register_hand("allegro", allegro.make_spec)
