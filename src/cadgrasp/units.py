"""The unit rule, in one place: every cadgrasp length is in metres.

A length beyond what a table-top scene can hold was almost surely written in millimetres. Each kind of length has
its limit here, and every reader that refuses such a value says so with :func:`millimetres_message`. (Mesh files
are the exception: their unit is guessed from the longest side, ``objects.user_meshes.UNIT_RANGES``.)
"""

MAX_OBJECT_SIZE_M = 1.0
"""No graspable object has a size parameter above 1 m."""
MAX_GRASP_TRANSLATION_M = 5.0
"""A wrist or grasp point farther than this from the table origin, on any axis."""
MAX_CAMERA_DISTANCE_M = 10.0
"""Camera translations, median depths and a cloud's median distance from its frame origin: a table-top camera is
within a few metres."""


def looks_like_millimetres(length_m: float, limit_m: float) -> bool:
    """True when a length [m] exceeds its kind's limit (one of this module's constants)."""
    return abs(length_m) > limit_m


def millimetres_message(where: str, what: str, fix: str = "write it in metres") -> str:
    """The one wording of the refusal: ``<where>: <what> looks like millimetres; <fix>``."""
    return f"{where}: {what} looks like millimetres; {fix}"
