"""``cadgrasp demo``: the learned pipeline on a bundled held-out scene, judged by the simulator.

By default (the learned demo): (1) load the bundled scene (a copy of the object-disjoint test scene
``data/test/loose_00000``, two objects) and render one seeded view of it; (2) run ``CADGrasp`` with the shipped
default weights (scene network -> wrist-pose diffusion -> IBS diffusion -> IBS ranking -> stage 2) on that view's
cloud; (3) simulate every returned grasp in the MuJoCo lift protocol (protocol and strict mode; each grasp's
target is the object its grasp point is on); (4) write the prediction's files (grasps, report with the
simulation verdicts and timings, PNG and HTML of the cloud, hands and predicted IBS) to ``--out``. The default
weights are briefly trained (docs/stage1.md): the demo reports the success it measures, whatever it is, and
exits 0 unless something fails.

``--oracle``: the oracle demo, no learned model: (1) evaluate the bundled hand-designed LEAP grasp of a box in
the MuJoCo lift protocol (protocol and strict mode); (2) compute its ground-truth sparse IBS from the
complete scene geometry and read it against one rendered view's partial cloud (``--ibs-source observed``,
the default; ``complete`` reads it against the complete scene, an oracle option); (3) throw the grasp away
and optimize a new one from the IBS alone (stage 2, k = 5); (4) evaluate that grasp; (5) write pictures of
the IBS with the optimized hand (PNG and interactive HTML) and the optimized grasp file to ``--out``.
"""

import argparse
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from cadgrasp.cli._common import add_json_flag, print_json
from cadgrasp.cli._config_args import add_config_arguments, config_from_args
from cadgrasp.cli._stage2_args import add_stage2_arguments, optimizer_from_args
from cadgrasp.cli.evaluate import format_result
from cadgrasp.errors import InputError
from cadgrasp.examples import BOX_GRASPS, BOX_SCENE, DEMO_SCENE
from cadgrasp.formats import load_grasps, load_scene, save_grasps
from cadgrasp.kinematics.registry import DEFAULT_HAND
from cadgrasp.pipeline import PipelineConfig
from cadgrasp.predict import PredictConfig
from cadgrasp.sim_eval import EvalConfig, EvalResult, evaluate_grasps, legacy_rules
from cadgrasp.stage1.learned import LearnedStage1Config

DEMO_GOAL_S = 60.0
"""The goal for the learned demo: at most this many seconds on 2 CPU cores (from the command's start in
``run_learned``: model loading, view, prediction and simulation; the interpreter's start, imports and the pictures
written after it not counted)."""

DEMO_PREDICT = PredictConfig(top=5, threads=1)
"""The learned demo's settings: the paper's 5 wrist poses per view, 5 grasps at most, one torch thread (on a
shared 2-core machine one thread was the faster for every model, docs/stage1.md)."""


@dataclass(frozen=True)
class DemoConfig:
    """Settings of ``cadgrasp demo``."""

    hand: str = DEFAULT_HAND
    """Hand of stage 2 (any registered hand; the LEAP-trained IBS drives it, e.g. allegro zero-shot)."""
    oracle: bool = False
    """Run the oracle demo instead: ground-truth IBS of a hand-designed box grasp, no learned model."""
    ibs_source: Literal["observed", "complete"] = "observed"
    """Oracle demo only: cloud the IBS is read against: one rendered view, or the complete scene (an oracle
    option)."""
    out: Path = Path("cadgrasp_demo")
    """Folder for the pictures, the grasps and the report."""
    pipeline: PipelineConfig = field(default_factory=lambda: PipelineConfig(skip_invalid=False))
    """Oracle demo: stage 2 (optimizer, device); it optimizes its one IBS even if it fails the force-closure
    filter. The learned demo takes the optimizer and device from here and keeps the official filter."""
    predict: PredictConfig = field(default_factory=lambda: DEMO_PREDICT)
    """Learned demo: ``CADGrasp`` (grasps returned, seed of the view and of the prediction, threads, stage 1)."""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="bundled held-out scene: predict with the learned pipeline, simulate, pictures",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_config_arguments(p, DemoConfig, exclude=["pipeline", "predict"])
    add_stage2_arguments(p)
    add_config_arguments(p, PipelineConfig, include=["device"], defaults=DemoConfig().pipeline)
    learned = "learned demo"
    add_config_arguments(p, PredictConfig, include=["top", "seed", "threads"], defaults=DEMO_PREDICT, group=learned)
    add_config_arguments(p, PipelineConfig, include=["ibs_rounds"], defaults=DEMO_PREDICT.pipeline, group=learned)
    add_config_arguments(
        p,
        LearnedStage1Config,
        include=["n_seeds", "wrist_top_k"],
        defaults=DEMO_PREDICT.stage1,
        group="learned demo: stage 1",
    )
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "oracle", False):
        return run_oracle(args)
    if hasattr(args, "ibs_source"):
        raise InputError("--ibs-source applies to the oracle demo; add --oracle (the learned demo reads the view)")
    return run_learned(args)


def learned_config(args: argparse.Namespace) -> tuple[DemoConfig, PredictConfig]:
    """The demo's and the prediction's configs from the flags."""
    pipeline = config_from_args(
        PipelineConfig,
        args,
        base=DEMO_PREDICT.pipeline,
        optimizer=optimizer_from_args(args, base=DEMO_PREDICT.pipeline.optimizer),
    )
    cfg = config_from_args(DemoConfig, args, pipeline=pipeline)
    stage1 = config_from_args(LearnedStage1Config, args, base=DEMO_PREDICT.stage1)
    predict = config_from_args(
        PredictConfig, args, base=DEMO_PREDICT, hand=cfg.hand, device=pipeline.device, stage1=stage1, pipeline=pipeline
    )
    return cfg, predict


def _evaluate(scene, grasps, config: EvalConfig) -> EvalResult:
    """``evaluate_grasps``, and an empty result for no grasp (nothing to simulate)."""
    if not len(grasps):
        return EvalResult(config.mode, grasps.hand, scene.name, [], config.to_dict())
    return evaluate_grasps(scene, grasps, config)


def run_learned(args: argparse.Namespace) -> int:
    import dataclasses

    from cadgrasp.predict import DEFAULT_WEIGHTS_NOTE, CADGrasp, save_prediction
    from cadgrasp.stage1 import OracleViewConfig, oracle_view

    t_start = time.perf_counter()
    cfg, pcfg = learned_config(args)
    scene = load_scene(DEMO_SCENE)
    ov = oracle_view(scene, config=OracleViewConfig(seed=pcfg.seed))
    obs = ov.observation
    if obs.image_hw is None:
        obs = dataclasses.replace(obs, image_hw=(ov.view.height, ov.view.width))
    model = CADGrasp.from_pretrained("default", config=pcfg)
    pred = model(obs, object_names=scene.object_names())
    grasps = pred.grasp_set()
    results = {m: _evaluate(scene, grasps, EvalConfig(mode=m)) for m in ("protocol", "strict")}
    n_ok = {m: sum(r.success for r in res.records) for m, res in results.items()}
    held = sum(r.held for r in results["strict"].records)
    per_grasp = [
        {
            "rank": i,
            "target": grasps.target[i],
            "protocol": results["protocol"].records[i].success,
            "protocol_reason": results["protocol"].records[i].reason,
            "strict": results["strict"].records[i].success,
            "strict_reason": results["strict"].records[i].reason,
            "lifted": results["strict"].records[i].lifted_objects,
            "held": results["strict"].records[i].held,
        }
        for i in range(len(pred))
    ]
    wall = {"wall_s": time.perf_counter() - t_start, "goal_s": DEMO_GOAL_S}
    wall["goal_met"] = bool(wall["wall_s"] <= DEMO_GOAL_S)
    evaluation = {
        "n": len(pred),
        "protocol_successes": n_ok["protocol"],
        "strict_successes": n_ok["strict"],
        "target_held": held,
        "per_grasp": per_grasp,
    }
    title = (
        f"CADGrasp ({DEFAULT_WEIGHTS_NOTE}) on held-out scene {scene.name}: {len(pred)} {pcfg.hand} grasps, "
        f"{n_ok['protocol']} protocol / {n_ok['strict']} strict successes in simulation"
    )
    files = save_prediction(
        pred,
        cfg.out,
        obs,
        config=pcfg,
        models=model.models,
        table={"source": "given", "T_table_camera": obs.T_table_camera.tolist(), "note": "rendered view"},
        title=title,
        extra={
            "demo": "learned",
            "scene": scene.name,
            "scene_file": DEMO_SCENE.name,
            "view": {"try_index": ov.try_index, "target_pixels": ov.target_pixels, "backend": ov.view.backend},
            "weights_note": DEFAULT_WEIGHTS_NOTE,
            "evaluation": evaluation,
            "demo_wall": wall,
        },
    )
    if args.json:
        print_json(
            {
                "demo": "learned",
                "scene": scene.name,
                "weights": model.models,
                "weights_note": DEFAULT_WEIGHTS_NOTE,
                "view": {"try_index": ov.try_index, "target_pixels": ov.target_pixels, "n_points": len(obs)},
                "n_candidates": pred.n_candidates,
                "n_valid": pred.n_valid,
                "grasps": pred.to_dict()["grasps"],
                "evaluation": {m: r.to_dict() for m, r in results.items()},
                "summary": evaluation,
                "timings_s": pred.timings,
                "demo_wall": wall,
                "config": {"hand": pcfg.hand, "out": str(cfg.out), "top": pcfg.top, "seed": pcfg.seed},
                "files": {k: str(v) for k, v in files.items()},
            }
        )
        return 0
    from cadgrasp.cli.predict import grasp_line, timing_line

    print(f"cadgrasp demo: the learned pipeline (CADGrasp) on the bundled held-out test scene {scene.name}")
    print(f"   {DEFAULT_WEIGHTS_NOTE}")
    px = ", ".join(f"{k} {v} px" for k, v in ov.target_pixels.items())
    print(
        f"1) one rendered view ({ov.view.backend}, seeded pose {ov.try_index}): {len(obs)} points; objects seen: {px}"
    )
    print(
        f"2) CADGrasp: {pred.n_candidates} IBS candidates, {pred.n_valid} passed the force-closure ranking, "
        + (f"{len(pred)} {pcfg.hand} grasps returned, best first:" if len(pred) else "so no grasp was made")
    )
    for i in range(len(pred)):
        print(grasp_line(pred, i))
    if len(pred):
        print("3) each grasp simulated (MuJoCo lift protocol; target = the object nearest its grasp point):")
        for res in results.values():
            print(format_result(res))
    else:
        print("3) nothing to simulate (try another --seed or more --wrist-top-k)")
    print(
        f"   measured: {n_ok['protocol']}/{len(pred)} protocol successes (an object lifted), {n_ok['strict']}/"
        f"{len(pred)} strict (the target lifted and held); with these weights this says little about CADGrasp"
    )
    print("4) " + timing_line(pred))
    verdict = "met" if wall["goal_met"] else "NOT met"
    print(f"   the demo so far: {wall['wall_s']:.1f} s (goal <= {DEMO_GOAL_S:.0f} s on 2 CPU cores: {verdict})")
    print("5) wrote " + ", ".join(str(v) for v in files.values()))
    return 0


def run_oracle(args: argparse.Namespace) -> int:
    """Today's oracle demo (``--oracle``), unchanged."""
    from cadgrasp.ibs.viz import layers, render_html, render_png
    from cadgrasp.pipeline import GraspPipeline
    from cadgrasp.stage1 import OracleStage1, oracle_view

    base = DemoConfig().pipeline
    pipeline = config_from_args(
        PipelineConfig, args, base=base, optimizer=optimizer_from_args(args, base=base.optimizer)
    )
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
    before_rule = evaluate_grasps(scene, res.grasps, legacy_rules(EvalConfig(mode="strict")))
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
                "optimized_strict_before": before_rule.to_dict(),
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
    print("   strict by the rule before the grasp-pose checks (no penetration or self-collision limit):")
    print(format_result(before_rule))
    print(f"5) wrote {out / f'optimized_{cfg.hand}.json'}, {pics[0]}, {pics[1]}")
    return 0
