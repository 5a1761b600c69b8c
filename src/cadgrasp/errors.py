"""Exception hierarchy. Every message names the problem and the fix.

Everything cadgrasp raises on purpose is a :class:`CadGraspError`; the CLI turns it into one line and exit
code 2. The subclasses that also derive from a builtin (``ValueError``, ``KeyError``) do so only so that
callers who catch the builtin keep working.
"""

from typing import Any


class CadGraspError(Exception):
    """Base class of every error cadgrasp raises on purpose."""


class AssetError(CadGraspError):
    """A third-party asset is missing, corrupt or cannot be fetched."""


class UnknownNameError(CadGraspError, KeyError):
    """An unknown hand, joint, link, object or preset name; the message lists the valid ones."""

    def __init__(self, kind: str, name: str, available: list[str] | tuple[str, ...]) -> None:
        self.kind, self.name, self.available = kind, name, list(available)
        super().__init__(f"unknown {kind} {name!r}; available: {', '.join(self.available) or '(none)'}")

    def __str__(self) -> str:  # KeyError would otherwise repr() the message
        return self.args[0]


class FormatError(CadGraspError, ValueError):
    """A file or in-memory structure does not follow a cadgrasp format."""


class SimulationError(CadGraspError):
    """MuJoCo could not simulate a model (compile error, instability)."""


class ConfigError(CadGraspError, ValueError):
    """A config field (or a function argument acting as one) has an invalid value.

    The message names the owner and field, the value and the valid range, e.g.
    ``IBSGrid.resolution = 1 is invalid: must be an integer >= 2``.
    """

    def __init__(self, owner: str, field: str, value: Any, allowed: str) -> None:
        self.owner, self.field, self.value, self.allowed = owner, field, value, allowed
        super().__init__(f"{owner}.{field} = {value!r} is invalid: {allowed}")


class InputError(CadGraspError, ValueError):
    """In-memory input (a scene, a point set, a tensor) cannot be used; the message says why and what to pass."""
