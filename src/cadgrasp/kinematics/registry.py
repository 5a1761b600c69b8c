"""The hand registry: built-in hands (LEAP, Allegro) and any hand registered with :func:`register_hand`."""

from collections.abc import Callable

from cadgrasp.errors import CadGraspError, UnknownNameError
from cadgrasp.kinematics.hands import allegro, leap
from cadgrasp.kinematics.spec import HandSpec

_REGISTRY: dict[str, Callable[[], HandSpec]] = {}
_CACHE: dict[str, HandSpec] = {}


def register_hand(name: str, factory: Callable[[], HandSpec], overwrite: bool = False) -> None:
    """Make ``get_hand(name)`` return ``factory()`` (built lazily, once)."""
    if name in _REGISTRY and not overwrite:
        raise CadGraspError(f"hand {name!r} is already registered; pass overwrite=True to replace it")
    _REGISTRY[name] = factory
    _CACHE.pop(name, None)


def list_hands() -> list[str]:
    return sorted(_REGISTRY)


def get_hand(name: str | HandSpec) -> HandSpec:
    """The spec of a registered hand; raises UnknownNameError listing the registered ones."""
    if isinstance(name, HandSpec):
        return name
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
