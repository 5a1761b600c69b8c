"""``cadgrasp demo``: the main job on the bundled example.

At this stage of the project it evaluates the bundled, hand-designed LEAP grasp of a box
(``cadgrasp/examples``) in both evaluator modes and prints the verdicts. The learned stages
are not part of it yet.
"""

import argparse

from cadgrasp.cli._common import add_json_flag, print_json
from cadgrasp.cli.evaluate import format_result
from cadgrasp.examples import BOX_GRASPS, BOX_SCENE
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.sim_eval import EvalConfig, evaluate_grasps


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="evaluate the bundled example grasp (both modes)", description=__doc__)
    p.add_argument("--hand", choices=sorted(BOX_GRASPS), default="leap")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    scene = load_scene(BOX_SCENE)
    grasps = load_grasps(BOX_GRASPS[args.hand])
    results = [evaluate_grasps(scene, grasps, EvalConfig(mode=m)) for m in ("protocol", "strict")]
    if args.json:
        print_json(
            {"scene": str(BOX_SCENE), "grasps": str(BOX_GRASPS[args.hand]), "results": [r.to_dict() for r in results]}
        )
        return 0
    print(
        f"cadgrasp demo: bundled scene {BOX_SCENE.name}, grasps {BOX_GRASPS[args.hand].name} "
        "(hand-designed; no learned model involved)"
    )
    for r in results:
        print(format_result(r))
    return 0
