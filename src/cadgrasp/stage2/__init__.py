"""Stage 2: IBS-constrained grasp-pose optimization (energies, batched AdamW, ranking by final energy)."""

from cadgrasp.stage2.energies import (
    contact_energy,
    ibs_penetration_energy,
    observed_penetration_energy,
    table_penetration_energy,
)
from cadgrasp.stage2.inputs import IBSInputs, InputConfig, prepare_inputs
from cadgrasp.stage2.optimizer import (
    ROTATION_PRIOR_WEIGHTS,
    EnergyWeights,
    IBSGraspOptimizer,
    OptimizationResult,
    OptimizerConfig,
    SettleConfig,
    optimizer_before,
)

__all__ = [
    "ROTATION_PRIOR_WEIGHTS",
    "EnergyWeights",
    "IBSGraspOptimizer",
    "IBSInputs",
    "InputConfig",
    "OptimizationResult",
    "OptimizerConfig",
    "SettleConfig",
    "contact_energy",
    "ibs_penetration_energy",
    "observed_penetration_energy",
    "optimizer_before",
    "table_penetration_energy",
    "prepare_inputs",
]
