"""Exception hierarchy. Every message names the problem and the fix."""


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
