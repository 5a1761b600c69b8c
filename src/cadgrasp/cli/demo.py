"""``cadgrasp demo``: the main job on the bundled example.

Until the learned stage 1 exists, this runs the oracle pipeline (``cadgrasp.pipeline`` with
``cadgrasp.stage1.OracleStage1``), labelled as such: (1) evaluate the bundled hand-designed LEAP grasp of a
box in the MuJoCo lift protocol (protocol and strict mode); (2) compute its ground-truth sparse IBS from the
complete scene geometry and read it against one rendered view's partial cloud (``--ibs-source observed``,
the default; ``complete`` reads it against the complete scene, an oracle option); (3) throw the grasp away
and optimize a new one from the IBS alone (stage 2, k = 5); (4) evaluate that grasp; (5) write pictures of
the IBS with the optimized hand (PNG and interactive HTML) and the optimized grasp file to ``--out``.
No trained model is involved.
"""

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from cadgrasp.cli._common import add_json_flag, print_json
from cadgrasp.cli._config_args import add_config_arguments, config_from_args
from cadgrasp.cli.evaluate import format_result
from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
from cadgrasp.formats import load_grasps, load_scene, save_grasps
from cadgrasp.optimize import OptimizerConfig
from cadgrasp.pipeline import PipelineConfig
from cadgrasp.sim_eval import EvalConfig, evaluate_grasps


@dataclass(frozen=True)
class DemoConfig:
    """Settings of ``cadgrasp demo``."""

    hand: str = "leap"
    """Hand optimized against the (LEAP) ground-truth IBS (any registered hand)."""
    ibs_source: Literal["observed", "complete"] = "observed"
    """Cloud the IBS is read against: one rendered view, or the complete scene (an oracle option)."""
    out: Path = Path("cadgrasp_demo")
    """Folder for the pictures and the optimized grasp."""
    pipeline: PipelineConfig = field(default_factory=lambda: PipelineConfig(skip_invalid=False))
    """Stage 2 (optimizer, device); the demo optimizes its one IBS even if it fails the force-closure filter."""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo", help="bundled example: evaluate, IBS, optimize from the IBS, evaluate, pictures", description=__doc__
    )
    add_config_arguments(p, DemoConfig, exclude=["pipeline"])
    add_config_arguments(p, OptimizerConfig, include=["iterations", "particles"])
    add_config_arguments(p, PipelineConfig, include=["device"], defaults=DemoConfig().pipeline)
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cadgrasp.ibs.viz import layers, render_html, render_png
    from cadgrasp.pipeline import GraspPipeline
    from cadgrasp.stage1 import OracleStage1, oracle_view

    base = DemoConfig().pipeline
    pipeline = config_from_args(PipelineConfig, args, base=base, optimizer=config_from_args(OptimizerConfig, args))
    cfg = config_from_args(DemoConfig, args, pipeline=pipeline)
    scene = load_scene(BOX_SCENE)
    designed = load_grasps(BOX_GRASPS["leap"])
    before = [evaluate_grasps(scene, designed, EvalConfig(mode=m)) for m in ("protocol", "strict")]
    observation = oracle_view(scene, ["box"]).observation if cfg.ibs_source == "observed" else None
    pipe = GraspPipeline(cfg.hand, OracleStage1(scene, designed, cfg.ibs_source), cfg.pipeline)
    res = pipe.run(observation)
    cand = res.candidates[0]
    ibs, cloud = cand.ibs, cand.cloud
    after = [evaluate_grasps(scene, res.grasps, EvalConfig(mode=m)) for m in ("protocol", "strict")]
    out = cfg.out
    out.mkdir(parents=True, exist_ok=True)
    save_grasps(res.grasps, out / f"optimized_{cfg.hand}.json")
    title = (
        f"ground-truth IBS of the bundled LEAP box grasp (Q = {cand.fc_score:.2f}, {cfg.ibs_source} cloud) and "
        f"the {cfg.hand} hand optimized from it"
    )
    lay = layers(ibs, cloud, res.grasps)
    pics = [
        str(render_png(lay, out / "ibs_optimized.png", title=title)),
        str(render_html(lay, out / "ibs_optimized.html", title=title)),
    ]
    if args.json:
        print_json(
            {
                "designed": [r.to_dict() for r in before],
                "ibs": {
                    "surface_voxels": len(ibs.occupancy),
                    "other_voxels": len(ibs.other),
                    "thumb_voxels": len(ibs.thumb),
                    "force_closure_score": cand.fc_score,
                    "force_closure_valid": cand.valid,
                    "ibs_source": cfg.ibs_source,
                },
                "optimized": [r.to_dict() for r in after],
                "optimization_s": res.timings["optimization"],
                "timings_s": res.timings,
                "energy": float(res.energy[0]),
                "config": {
                    "hand": cfg.hand,
                    "ibs_source": cfg.ibs_source,
                    "out": str(cfg.out),
                    "iterations": cfg.pipeline.optimizer.iterations,
                    "particles": cfg.pipeline.optimizer.particles,
                    "device": cfg.pipeline.device,
                },
                "files": pics,
            }
        )
        return 0
    print(f"cadgrasp demo (oracle pipeline: ground-truth IBS, no learned model): scene {BOX_SCENE.name}")
    print("1) bundled hand-designed LEAP grasp:")
    for r in before:
        print(format_result(r))
    print(
        f"2) its ground-truth sparse IBS: {len(ibs.occupancy)} surface voxels, {len(ibs.other)} other-finger "
        f"and {len(ibs.thumb)} thumb contact voxels; force-closure score Q = {cand.fc_score:.2f} against the "
        f"{cfg.ibs_source} cloud"
    )
    print(
        f"3) {cfg.hand} grasp optimized from the IBS alone: energy {res.energy[0]:.3f}, "
        f"{res.timings['optimization']:.1f} s"
    )
    print("4) the optimized grasp:")
    for r in after:
        print(format_result(r))
    print(f"5) wrote {out / f'optimized_{cfg.hand}.json'}, {pics[0]}, {pics[1]}")
    return 0
