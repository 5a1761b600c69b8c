"""The old name of :mod:`cadgrasp.stage2`, kept for one release: the package was renamed so that the folder list
reads as the pipeline (stage1, stage2). ``import cadgrasp.optimize`` (and its submodules) still works, with a
``DeprecationWarning``; use ``cadgrasp.stage2``."""

import importlib
import pkgutil
import sys
import warnings

import cadgrasp.stage2 as _stage2
from cadgrasp.stage2 import *  # noqa: F403
from cadgrasp.stage2 import __all__  # noqa: F401

warnings.warn(
    "cadgrasp.optimize is now cadgrasp.stage2; the old name goes in the next release", DeprecationWarning, stacklevel=2
)
for _mod in pkgutil.iter_modules(_stage2.__path__):
    sys.modules[f"{__name__}.{_mod.name}"] = importlib.import_module(f"cadgrasp.stage2.{_mod.name}")
