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
from pathlib import Path

from cadgrasp.cli._common import add_json_flag, check_device, hand_name, print_json
from cadgrasp.cli.evaluate import format_result
from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
from cadgrasp.formats import load_grasps, load_scene, save_grasps
from cadgrasp.sim_eval import EvalConfig, evaluate_grasps


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo", help="bundled example: evaluate, IBS, optimize from the IBS, evaluate, pictures", description=__doc__
    )
    p.add_argument(
        "--hand",
        type=hand_name,
        default="leap",
        help="any registered hand, optimized against the (LEAP) ground-truth IBS (default: leap)",
    )
    p.add_argument(
        "--ibs-source",
        choices=["observed", "complete"],
        default="observed",
        help="cloud the IBS is read against: one rendered view, or the complete scene (oracle) (default: observed)",
    )
    p.add_argument("--device", default="cpu", help="torch device of stage 2, cpu or cuda[:N] (default: cpu)")
    p.add_argument(
        "--out", default="cadgrasp_demo", help="folder for pictures and the optimized grasp (default: cadgrasp_demo)"
    )
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cadgrasp.ibs.viz import layers, render_html, render_png
    from cadgrasp.pipeline import GraspPipeline, PipelineConfig
    from cadgrasp.stage1 import OracleStage1, oracle_view

    device = check_device(args.device)
    scene = load_scene(BOX_SCENE)
    designed = load_grasps(BOX_GRASPS["leap"])
    before = [evaluate_grasps(scene, designed, EvalConfig(mode=m)) for m in ("protocol", "strict")]
    observation = oracle_view(scene, ["box"]).observation if args.ibs_source == "observed" else None
    pipe = GraspPipeline(
        args.hand, OracleStage1(scene, designed, args.ibs_source), PipelineConfig(skip_invalid=False, device=device)
    )
    res = pipe.run(observation)
    cand = res.candidates[0]
    ibs, cloud = cand.ibs, cand.cloud
    after = [evaluate_grasps(scene, res.grasps, EvalConfig(mode=m)) for m in ("protocol", "strict")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    save_grasps(res.grasps, out / f"optimized_{args.hand}.json")
    title = (
        f"ground-truth IBS of the bundled LEAP box grasp (Q = {cand.fc_score:.2f}, {args.ibs_source} cloud) and "
        f"the {args.hand} hand optimized from it"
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
                    "ibs_source": args.ibs_source,
                },
                "optimized": [r.to_dict() for r in after],
                "optimization_s": res.timings["optimization"],
                "timings_s": res.timings,
                "energy": float(res.energy[0]),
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
        f"{args.ibs_source} cloud"
    )
    print(
        f"3) {args.hand} grasp optimized from the IBS alone: energy {res.energy[0]:.3f}, "
        f"{res.timings['optimization']:.1f} s"
    )
    print("4) the optimized grasp:")
    for r in after:
        print(format_result(r))
    print(f"5) wrote {out / f'optimized_{args.hand}.json'}, {pics[0]}, {pics[1]}")
    return 0
