"""Forward kinematics and point transport with few torch ops, for the optimizer's inner loop.

``LevelFK`` (``cadgrasp.kinematics.level_fk``) evaluates the kinematic tree level by level. ``PointCarrier``
(``cadgrasp.kinematics.point_carrier``, shared with grasp synthesis) carries the points of every set the energies
need, concatenated, by one matmul and one gather. Same frames and values as ``HandModel`` (tested against it); only
the op count differs. Both live in ``cadgrasp.kinematics`` now and stay importable here.
"""

from cadgrasp.kinematics.level_fk import LevelFK
from cadgrasp.kinematics.point_carrier import PointCarrier

__all__ = ["LevelFK", "PointCarrier"]
