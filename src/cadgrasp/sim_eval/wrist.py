"""The wrist's path: a carriage driven towards the waypoints as the original's PD base is.

The original (IsaacGym, DexGraspNet 2.0 protocol) moves the hand by PD drives on 6 virtual joints (stiffness 800,
damping 20), their targets interpolated linearly between the waypoints. A PD-driven body lags and overshoots a
little and, above all, starts and stops smoothly: at the start of the lift its target jumps from rest to 0.2 m/s
and the hand accelerates over ~50 ms. cadgrasp's wrist is welded stiffly (5 ms) to a mocap body; moving that body
straight along the interpolated waypoints jerks the hand to 0.2 m/s within a few milliseconds, which shakes
borderline grasps loose that the original holds (docs/evaluator.md, "The wrist"). So the mocap body follows
:class:`WristCarriage`: a point of the hand's mass pulled towards the interpolated waypoint by the drive's spring
and damper, integrated exactly over each physics step (the waypoint is constant within one). The carriage does not
feel the contact forces on the hand (the weld holds the hand to it), which the original's compliant base does:
the squeeze is internal to the hand and the object, and what the lift needs is the smooth start.

Only the translation goes through the carriage: every waypoint of a trial has the same rotation, and the
original's rotational drives (800 N·m/rad on the hand's ~2e-3 kg·m²) are stiff.
"""

import numpy as np
import torch

from cadgrasp.errors import ConfigError


def step_matrix(mass_kg: float, stiffness_n_m: float, damping_n_s_m: float, dt_s: float) -> np.ndarray:
    """(2, 2) exact map of [x - target, v] over ``dt_s`` for m x'' = -k (x - target) - c x' with the target fixed:
    expm(A dt), A = [[0, 1], [-k/m, -c/m]]."""
    if not (mass_kg > 0 and stiffness_n_m > 0 and damping_n_s_m >= 0 and dt_s > 0):
        raise ConfigError(
            "WristCarriage",
            "mass/stiffness/damping/dt",
            (mass_kg, stiffness_n_m, damping_n_s_m, dt_s),
            "need mass > 0 [kg], stiffness > 0 [N/m], damping >= 0 [N s/m], dt > 0 [s]",
        )
    A = np.array([[0.0, 1.0], [-stiffness_n_m / mass_kg, -damping_n_s_m / mass_kg]]) * dt_s
    return torch.linalg.matrix_exp(torch.from_numpy(A)).numpy()


class WristCarriage:
    """Position [m] (3,) of the wrist's mocap target: a carriage of ``mass_kg`` at rest at ``x0`` (table frame),
    pulled towards the target given to each :meth:`step` by a spring of ``stiffness_n_m`` and a damper of
    ``damping_n_s_m``; ``dt_s`` is the physics timestep."""

    def __init__(self, x0: np.ndarray, mass_kg: float, stiffness_n_m: float, damping_n_s_m: float, dt_s: float):
        self.phi = step_matrix(mass_kg, stiffness_n_m, damping_n_s_m, dt_s)
        self.x = np.array(x0, dtype=float).reshape(3)
        self.v = np.zeros(3)

    def step(self, target: np.ndarray) -> np.ndarray:
        """Advance one physics step towards ``target`` (3,) [m], held fixed over the step; the new position."""
        e = self.x - target
        (a, b), (c, d) = self.phi
        self.x, self.v = target + a * e + b * self.v, c * e + d * self.v
        return self.x
