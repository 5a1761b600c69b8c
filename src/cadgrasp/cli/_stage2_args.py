"""Stage-2 flags shared by ``predict``, ``demo``, ``bench main|ablation|runtime`` and ``bench oracle``: the optimizer's
iterations, learning rate and its step, particles and penetration search radius (``--nearest-radius-m``; ``none``:
unbounded), the IBS penetration and contact weights (``--penetration-weight``, ``--contact-weight``), the table term
(``--table-weight``, ``--table-margin-m``), the observed-surface term (``--observed-weight``, ``--observed-shell-m``)
the wrist-rotation prior (``--rotation-weight``), and the cover (``--self-cover-weight``, ``--cover-surface``: the
geometry the judge's grasp-pose checks measure on), the settling phase (``--settle-iterations``, ``--settle-margin-m``,
``--settle-weight``, ``--settle-contact-scale``, ``--settle-self-cover``, ``--[no-]settle-move-wrist``,
``--settle-rank-weight``); for
``bench oracle`` also the seed of the particles' initialization (``--stage2-seed``).

``cadgrasp.stage2`` (torch) is imported inside the functions, as the other subcommands do, so that building
the parser stays cheap."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from cadgrasp.cli._config_args import add_config_arguments, config_from_args

if TYPE_CHECKING:
    from cadgrasp.stage2 import OptimizerConfig


def add_stage2_arguments(p: argparse.ArgumentParser, group: str | None = None, seed: bool = False) -> None:
    """``seed``: also ``--stage2-seed`` (``OptimizerConfig.seed``), for commands without a seed of their own
    (``predict`` and ``demo`` have ``--seed``, which seeds stage 2 too)."""
    from cadgrasp.stage2 import EnergyWeights, OptimizerConfig, SettleConfig

    target = p.add_argument_group(group) if group else p  # one group for the flags of both classes
    include = ["iterations", "lr", "lr_step", "particles", "nearest_radius_m", "table_margin_m", "observed_shell_m"]
    include += ["cover_surface", "cover_contacts"]
    include += ["seed"] if seed else []
    add_config_arguments(target, OptimizerConfig, include=include, rename={"seed": "stage2_seed"})
    add_config_arguments(
        target,
        EnergyWeights,
        include=["penetration", "contact", "table", "observed", "rotation", "self_cover"],
        rename={
            "self_cover": "self_cover_weight",
            "penetration": "penetration_weight",
            "contact": "contact_weight",
            "table": "table_weight",
            "observed": "observed_weight",
            "rotation": "rotation_weight",
        },
    )
    settle = ["iterations", "margin_m", "weight", "contact_scale", "self_cover", "move_wrist", "rank_weight"]
    add_config_arguments(target, SettleConfig, include=settle, rename={k: f"settle_{k}" for k in settle})


def optimizer_from_args(args: argparse.Namespace, base: OptimizerConfig | None = None) -> OptimizerConfig:
    """The ``OptimizerConfig`` of ``base`` (default: the dataclass defaults) with the flags given."""
    from cadgrasp.stage2 import EnergyWeights, OptimizerConfig, SettleConfig

    base = base or OptimizerConfig()
    weights = config_from_args(EnergyWeights, args, base=base.weights)
    settle = config_from_args(SettleConfig, args, base=base.settle)
    return config_from_args(OptimizerConfig, args, base=base, weights=weights, settle=settle)
