"""``cadgrasp synth DIR``: synthesize, simulate and keep grasps for every object of every scene in DIR.

DIR is the dataset folder (``docs/formats.md``): writes DIR/grasps/<scene>.npz (validated grasps with their
grasp point and verdicts) with the job's manifest and config, then graspness labels
DIR/graspness/<scene>/view_XXXX.npz for the scenes' rendered views (if any). Every later job (``cadgrasp
ibs DIR``, ``bench oracle``) finds the grasps there. Resumable: rerun the same command after an interruption.
"""

import argparse

from cadgrasp.cli._common import add_json_flag, check_device, print_json, progress_bar


def add_parser(sub: argparse._SubParsersAction) -> None:
    from cadgrasp.data.synth import SynthRequest

    d = SynthRequest()
    p = sub.add_parser("synth", help="grasp-data synthesis: validated grasps and graspness labels", description=__doc__)
    p.add_argument("dir", help="the dataset folder (scene files from `cadgrasp scenes generate`)")
    p.add_argument("--hand", default=d.hand, help=f"a registered hand (default {d.hand})")
    p.add_argument(
        "--grasps-per-object",
        type=int,
        default=d.grasps_per_object,
        help=f"validated grasps kept per object (default {d.grasps_per_object})",
    )
    p.add_argument("--seed", type=int, default=d.seed, help=f"run seed (default {d.seed})")
    p.add_argument("--batch", type=int, default=d.batch, help=f"candidates optimized per round (default {d.batch})")
    p.add_argument(
        "--max-rounds", type=int, default=d.max_rounds, help=f"rounds per object at most (default {d.max_rounds})"
    )
    p.add_argument(
        "--iterations",
        type=int,
        default=d.synth.iterations,
        help=f"optimizer steps per round (default {d.synth.iterations})",
    )
    p.add_argument("--device", default="cpu", help="cpu or cuda (optimization; simulation runs on the CPU)")
    p.add_argument("--workers", type=int, default=None, help="processes, one scene each (default: all cores on cpu)")
    p.add_argument("--no-graspness", action="store_true", help="skip graspness labels for rendered views")
    p.add_argument(
        "--overwrite", action="store_true", help="recompute every scene even if DIR/grasps was made with other options"
    )
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import os
    from dataclasses import replace
    from pathlib import Path

    from cadgrasp.data.layout import DatasetLayout
    from cadgrasp.data.synth import SynthRequest, synthesize_dataset

    device = check_device(args.device)
    d = SynthRequest()
    req = SynthRequest(
        args.hand,
        args.grasps_per_object,
        args.seed,
        args.batch,
        args.max_rounds,
        replace(d.synth, iterations=args.iterations),
        d.validation,
    )
    workers = args.workers or (os.cpu_count() or 1 if device == "cpu" else 1)
    with progress_bar(0, "synth", enabled=not args.json, unit="scene") as bar:
        s = synthesize_dataset(args.dir, req, device=device, progress=bar, workers=workers, overwrite=args.overwrite)
    out = {"grasps": s}
    layout = DatasetLayout(Path(args.dir))
    if not args.no_graspness and any(layout.list_views(n) for n in layout.scene_names()):
        from cadgrasp.data.graspness import compute_dataset_graspness

        with progress_bar(0, "graspness", enabled=not args.json, unit="scene") as bar:
            out["graspness"] = compute_dataset_graspness(args.dir, progress=bar, overwrite=args.overwrite)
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
