"""cadgrasp: collision-aware dexterous grasping in cluttered scenes (CADGrasp) on MuJoCo and PyTorch.

The public names below are imported on first use (PEP 562), so ``import cadgrasp.errors`` and the CLI's
start-up do not pay for torch and MuJoCo until a stage needs them.
"""

import importlib as _importlib
import os as _os

# Headless offscreen rendering by default; must be set before mujoco is first imported.
_os.environ.setdefault("MUJOCO_GL", "egl")

from cadgrasp.errors import CadGraspError  # noqa: E402
from cadgrasp.version import __version__  # noqa: E402

_LAZY = {
    "HandModel": "cadgrasp.kinematics",
    "HandSpec": "cadgrasp.kinematics",
    "get_hand": "cadgrasp.kinematics",
    "list_hands": "cadgrasp.kinematics",
    "register_hand": "cadgrasp.kinematics",
}

__all__ = ["CadGraspError", "__version__", *_LAZY]


def __getattr__(name: str) -> object:
    if name in _LAZY:
        return getattr(_importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'cadgrasp' has no attribute {name!r}")
