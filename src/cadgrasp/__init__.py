"""cadgrasp: collision-aware dexterous grasping in cluttered scenes (CADGrasp) on MuJoCo and PyTorch."""

import os as _os

# Headless offscreen rendering by default; must be set before mujoco is first imported.
_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0.dev0"

from cadgrasp.errors import CadGraspError
from cadgrasp.kinematics import HandModel, HandSpec, get_hand, list_hands, register_hand

__all__ = ["CadGraspError", "HandModel", "HandSpec", "__version__", "get_hand", "list_hands", "register_hand"]
