"""``cadgrasp hands list|check``: the registered hands and a smoke check of each."""

import argparse
import inspect

from cadgrasp.cli._common import add_json_flag, float_above, hand_name, int_at_least, print_json
from cadgrasp.kinematics import get_hand, list_hands


def add_parser(sub: argparse._SubParsersAction) -> None:
    from cadgrasp.sim_eval.hand_check import check_hand

    # The check's own signature holds the defaults (it has no config dataclass).
    defaults = {k: v.default for k, v in inspect.signature(check_hand).parameters.items()}
    p = sub.add_parser("hands", help="list or check the registered hands", description=__doc__)
    hs = p.add_subparsers(dest="hands_command", required=True, metavar="{list,check}")
    lp = hs.add_parser("list", help="list the registered hands", description="The registered hands.")
    add_json_flag(lp)
    lp.set_defaults(func=run_list)
    cp = hs.add_parser(
        "check",
        help="compile, simulate and FK-check a hand",
        description="Compile the hand's MJCF, simulate it floating for a while and compare our FK with MuJoCo's.",
    )
    cp.add_argument("--hand", type=hand_name, required=True, help="a registered hand (cadgrasp hands list)")
    cp.add_argument(
        "--fk-samples",
        type=int_at_least(1),
        default=defaults["fk_samples"],
        help="random joint configurations for the FK comparison (default: %(default)s)",
    )
    cp.add_argument(
        "--sim-seconds",
        type=float_above(0.0),
        default=defaults["sim_seconds"],
        help="simulated time: half holding the open pose, half after a joint step [s] (default: %(default)s)",
    )
    add_json_flag(cp)
    cp.set_defaults(func=run_check)


def run_list(args: argparse.Namespace) -> int:
    rows = [{"name": n, "joints": get_hand(n).num_joints, "description": get_hand(n).description} for n in list_hands()]
    if args.json:
        print_json(rows)
    else:
        for r in rows:
            print(f"{r['name']:10s} {r['joints']:2d} joints  {r['description']}")
    return 0


def run_check(args: argparse.Namespace) -> int:
    from cadgrasp.sim_eval.hand_check import check_hand

    rep = check_hand(args.hand, sim_seconds=args.sim_seconds, fk_samples=args.fk_samples)
    if args.json:
        print_json(rep)
    else:
        print(f"hand {rep['hand']}: {'OK' if rep['ok'] else 'PROBLEMS'}")
        print(f"  MJCF            {rep['mjcf']}")
        print(f"  joints          {rep['num_joints']} ({', '.join(rep['joint_names'])})")
        print(f"  compile         {rep['compile_s'] * 1000:.1f} ms, {rep['num_collision_geoms']} collision geoms")
        print(f"  FK vs MuJoCo    max {rep['fk_max_error_m']:.2e} m over {rep['fk_samples']} random poses")
        print(
            f"  simulation      {rep['sim_seconds']:.2f} s, warnings: {rep['sim_warnings'] or 'none'}, "
            f"joint tracking {rep['sim_joint_tracking_error_rad']:.1e} rad"
        )
        for prob in rep["problems"]:
            print(f"  problem: {prob}")
    return 0 if rep["ok"] else 1
