"""``cadgrasp synth DIR``: synthesize, simulate and keep grasps for every object of every scene in DIR.

Writes DIR/grasps/<scene>.npz (validated grasps with their grasp point and verdicts) and
DIR/grasps/manifest.json, then graspness labels DIR/graspness/<scene>/view_XXXX.npz for the scenes'
rendered views (if any). Resumable: rerun the same command after an interruption.
"""

import argparse

from cadgrasp.cli._common import add_json_flag, check_device, print_json


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="grasp-data synthesis: validated grasps and graspness labels", description=__doc__)
    p.add_argument("dir", help="a scene folder (cadgrasp scenes generate)")
    p.add_argument("--hand", default="leap")
    p.add_argument("--grasps-per-object", type=int, default=8, help="validated grasps to keep per object")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=int, default=32, help="candidates optimized together per round")
    p.add_argument("--max-rounds", type=int, default=2, help="rounds of candidates per object at most")
    p.add_argument("--iterations", type=int, default=None, help="optimizer steps per round (default 200)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (optimization; simulation runs on the CPU)")
    p.add_argument("--workers", type=int, default=None, help="processes, one scene each (default: all cores on cpu)")
    p.add_argument("--out", default=None, help="grasp folder (default DIR/grasps)")
    p.add_argument("--no-graspness", action="store_true", help="skip graspness labels for rendered views")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from cadgrasp.data.synth import SynthRequest, synthesize_dataset
    from cadgrasp.synthesis.synthesizer import SynthConfig

    device = check_device(args.device)
    synth = SynthConfig() if args.iterations is None else SynthConfig(iterations=args.iterations)
    req = SynthRequest(args.hand, args.grasps_per_object, args.seed, args.batch, args.max_rounds, synth)
    import os

    workers = args.workers or (os.cpu_count() or 1 if device == "cpu" else 1)
    s = synthesize_dataset(args.dir, req, device=device, out=args.out, progress=not args.json, workers=workers)
    out = {"grasps": s}
    views = Path(args.dir) / "views"
    if not args.no_graspness and args.out is None and views.is_dir() and any(views.iterdir()):
        from cadgrasp.data.graspness import compute_dataset_graspness

        out["graspness"] = compute_dataset_graspness(args.dir, progress=not args.json)
    if args.json:
        print_json(out)
        return 0
    rej = ", ".join(f"{k} {v}" for k, v in s["rejected"].items() if v)
    print(
        f"{s['kept']} {args.hand} grasps kept in {s['out']}; {s['validated']} of {s['candidates']} candidates "
        f"validated ({s['success_fraction']:.0%}; rejected: {rej or 'none'}); {s['strict_success']} kept ones also "
        f"pass strict mode"
    )
    print(
        f"  {s['scenes']} scenes ({s['scenes_skipped']} already done), {s['objects']} objects; optimize "
        f"{s['optimize_s']:.0f} s, simulate {s['simulate_s']:.0f} s (summed over {workers} workers) on {device}; "
        f"this run: {s['wall_s']:.0f} s wall"
    )
    if "graspness" in out:
        g = out["graspness"]
        print(f"  graspness labels: {g['views_labelled']} views labelled, {g['views_skipped']} up to date")
    return 0
