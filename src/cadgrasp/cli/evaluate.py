"""``cadgrasp eval SCENE GRASPS``: run grasps through the MuJoCo lift protocol and print verdicts.

The earlier form ``cadgrasp eval --scene SCENE --grasps GRASPS`` still works for one release, with a deprecation
line (``cli.main.current_grammar``)."""

import argparse

from cadgrasp.cli._common import add_json_flag, int_at_least, print_json
from cadgrasp.cli._config_args import add_config_arguments, config_from_args
from cadgrasp.formats import load_grasps, load_scene
from cadgrasp.sim_eval import EvalConfig, EvalResult, evaluate_grasps
from cadgrasp.sim_eval.config import MODES


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate grasps in a scene (lift protocol, MuJoCo)", description=__doc__)
    p.add_argument("scene", metavar="SCENE", help="the scene file (scene.json) the grasps were made for")
    p.add_argument("grasps", metavar="GRASPS", help="grasp file (.json or .npz) of a registered hand")
    add_config_arguments(
        p,
        EvalConfig,
        include=["mode", "n_workers"],
        rename={"n_workers": "workers"},
        choices={"mode": MODES},
        # NOTE: EvalConfig accepts any n_workers; 0 or less would fail deep inside the thread pool.
        types_={"n_workers": int_at_least(1)},
    )
    add_json_flag(p)
    p.set_defaults(func=run)


def format_result(res: EvalResult) -> str:
    lines = [f"scene {res.scene!r}, hand {res.hand!r}, mode {res.mode}"]
    for r in res.records:
        verdict = "SUCCESS" if r.success else f"FAIL ({r.reason})"
        lifts = ", ".join(f"{k} {v * 100:+.1f} cm" for k, v in r.lift_height_m.items()) or "-"
        lines.append(
            f"  grasp {r.index:3d}: {verdict:28s} target {r.target}; lift {lifts}; "
            f"pre-grasp clearance {r.pregrasp_clearance_m * 1000:.1f} mm; contacts {r.contacts_after_lift}"
        )
    n_ok = sum(r.success for r in res.records)
    lines.append(f"success rate: {res.success_rate:.3f} ({n_ok}/{res.n}, {res.mode} mode)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(EvalConfig, args)
    scene = load_scene(args.scene)
    grasps = load_grasps(args.grasps)
    res = evaluate_grasps(scene, grasps, cfg)
    if args.json:
        print_json(res.to_dict())
    else:
        print(format_result(res))
    return 0
