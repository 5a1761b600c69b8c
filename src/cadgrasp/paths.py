"""Where cadgrasp keeps fetched assets.

The cache root is ``$CADGRASP_HOME`` when set, else the platform's user cache
folder (``~/.cache/cadgrasp`` on Linux). Nothing depends on the working directory.
"""

import os
from pathlib import Path


def cache_root() -> Path:
    """Root of the asset cache (``$CADGRASP_HOME`` or ``~/.cache/cadgrasp``)."""
    env = os.environ.get("CADGRASP_HOME")
    if env:
        return Path(env).expanduser().resolve()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return (base / "cadgrasp").resolve()


def offline() -> bool:
    """True when ``CADGRASP_OFFLINE=1``: never download, fail with instructions instead."""
    return os.environ.get("CADGRASP_OFFLINE", "").strip().lower() in ("1", "true", "yes")
