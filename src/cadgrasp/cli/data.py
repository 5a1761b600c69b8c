"""``cadgrasp data info DIR``: what a dataset folder holds, read from its files (``docs/data.md``);
``cadgrasp data ibs-filter DIR``: apply synthesis's IBS force-closure filter to a folder made before it;
``cadgrasp data merge SRC DEST``: bring the grasps of scenes synthesized in another folder into a dataset;
``cadgrasp data repair DIR``: bring a folder validated before the judge's grasp-pose rules under them;
``cadgrasp data prepare DIR``: views, graspness and IBS labels of a synthesized folder, for training and benchmarks;
``cadgrasp data attempts DIR``: stage 2's particles of the stored grasps' IBS, simulated: the grasp critic's data.

Scenes per density, distinct objects, grasps and hand, the object split, the kept grasps' contact gaps and
held / target-lifted / robust fractions (from the grasp files' columns), and the share of stored IBS labels
that pass the force-closure filter against their complete scene. A value the files do not hold is
reported as none, with a note saying why.
"""

import argparse

from cadgrasp.cli._common import (
    add_json_flag,
    add_ray_flag,
    dataset_folder,
    device_name,
    executor_from_args,
    int_at_least,
    print_json,
    progress_bar,
)
from cadgrasp.cli._config_args import add_config_arguments, config_from_args


def add_parser(sub: argparse._SubParsersAction) -> None:
    from cadgrasp.data.info import InfoConfig

    p = sub.add_parser("data", help="dataset folders: `data info DIR` reports what one holds", description=__doc__)
    s = p.add_subparsers(
        dest="data_command", required=True, metavar="{info,prepare,graspness,ibs-filter,merge,repair,attempts}"
    )
    i = s.add_parser(
        "info", help="counts, split, contact gaps and label fractions of a dataset folder", description=__doc__
    )
    i.add_argument("dir", metavar="DIR", help="the dataset folder (scene files from `cadgrasp scenes generate DIR`)")
    add_config_arguments(i, InfoConfig, include=["ibs", "physics"])
    add_json_flag(i)
    i.set_defaults(func=run_info)
    pr = s.add_parser(
        "prepare",
        help="views, graspness and IBS labels of a synthesized folder: what training and the benchmarks read",
        description="Renders every scene's views, labels their graspness from the stored grasps and labels every "
        "stored grasp's IBS (with every view's visibility flags), each step a resumable job that skips what is "
        "done and reuses the settings the folder was made with (cadgrasp.data.prepare). The grasps come from "
        "`cadgrasp synth DIR` first. Rerun as it is after an interruption.",
    )
    pr.add_argument("dir", metavar="DIR", help="the dataset folder (scene files and DIR/grasps/ from `cadgrasp synth`)")
    pr.add_argument(
        "--views",
        type=int_at_least(1),
        default=None,
        help="views per scene for a folder not rendered yet (default: the folder's own count, else 16)",
    )
    pr.add_argument(
        "--device", type=device_name, default="cpu", help="cpu or cuda[:N] for the IBS labels (default: cpu)"
    )
    add_ray_flag(pr)
    add_json_flag(pr)
    pr.set_defaults(func=run_prepare)
    gr = s.add_parser(
        "graspness",
        help="graspness labels of every rendered view from the stored grasps (resumable)",
        description="Labels every view DIR/views/<scene>/view_XXXX.npz with per-point graspness from the stored "
        "grasps into DIR/graspness/ (cadgrasp.data.graspness), redoing a scene whose scene, grasp or view files "
        "changed; `cadgrasp synth` runs it after synthesis unless --no-graspness, `cadgrasp data prepare` as its "
        "second step.",
    )
    gr.add_argument("dir", metavar="DIR", help="the dataset folder (DIR/views/ and DIR/grasps/)")
    gr.add_argument(
        "--overwrite", action="store_true", help="relabel even if DIR/graspness was made with other settings"
    )
    add_ray_flag(gr)
    add_json_flag(gr)
    gr.set_defaults(func=run_graspness)
    f = s.add_parser(
        "ibs-filter",
        help="drop stored grasps whose IBS fails the force-closure filter (folders synthesized before it)",
        description="Labels every stored grasp's IBS against its complete scene and drops those that fail the "
        "force-closure filter, as `cadgrasp synth` now does (cadgrasp.data.ibs_filter); the job's config then "
        "records the filter, so `cadgrasp synth DIR` resumes the folder. Rerun as it is after an interruption.",
    )
    f.add_argument("dir", metavar="DIR", help="the dataset folder (DIR/grasps/ from `cadgrasp synth`)")
    add_json_flag(f)
    f.set_defaults(func=run_ibs_filter)
    g = s.add_parser(
        "merge",
        help="copy the grasps of scenes synthesized in another folder (same settings) into a dataset",
        description="For every scene SRC finished with DEST's synthesis settings (or settings DEST was grown from), "
        "whose grasp file still checks and whose scene file is DEST's: copies SRC/grasps/<scene>.npz and its "
        "manifest entry into DEST, unless DEST finished the scene itself; reports why any other scene was not "
        "merged (cadgrasp.data.merge). Rerun as it is after an interruption.",
    )
    g.add_argument(
        "src", metavar="SRC", help="a folder synthesized with `cadgrasp synth SRC` (copies of DEST's scenes)"
    )
    g.add_argument("dest", metavar="DEST", help="the dataset folder to merge into")
    g.add_argument("--dry-run", action="store_true", help="check and report, write nothing (default: off)")
    add_json_flag(g)
    g.set_defaults(func=run_merge)
    r = s.add_parser(
        "repair",
        help="validate stored grasps under today's judge rules, refine failing ones (crossed fingers), drop the rest",
        description="Validates every stored grasp again under today's rules (strict mode fails self_collision and "
        "grasp_penetration); one that fails is refined (its fingers moved off each other, its contacts kept) and "
        "validated again, and dropped when it still fails (cadgrasp.data.repair). The job's config then records "
        "today's validation, so `cadgrasp synth DIR --grow` continues the folder. Rerun as it is after an "
        "interruption: repaired scenes are skipped.",
    )
    r.add_argument("dir", metavar="DIR", help="the dataset folder (DIR/grasps/ from `cadgrasp synth`)")
    r.add_argument("--workers", type=int, default=1, help="worker processes, one scene each (default: 1)")
    add_json_flag(r)
    r.set_defaults(func=run_repair)
    from cadgrasp.data.attempts import AttemptsConfig

    a = s.add_parser(
        "attempts",
        help="stage 2's particles of the stored grasps' ground-truth IBS, each simulated: the grasp critic's data",
        description="For every scene with stored grasps: the ground-truth IBS of some of them, read against the "
        "oracle's single view and the complete scene, optimized by stage 2, and every particle judged in protocol "
        "and strict mode, into DIR/attempts/<scene>.npz with the observed cloud near each grasp "
        "(cadgrasp.data.attempts). Resumable: rerun as it is after an interruption. Train the critic on it with "
        "`cadgrasp train critic DIR`.",
    )
    a.add_argument("dir", metavar="DIR", help="the dataset folder (scene files and DIR/grasps/)")
    add_config_arguments(a, AttemptsConfig, include=["hand", "grasps_per_scene", "sources", "seed"])
    a.add_argument("--scenes", nargs="+", default=None, metavar="SCENE", help="only these scenes (default: all)")
    a.add_argument("--workers", type=int_at_least(1), default=1, help="worker processes, one scene each (default 1)")
    a.add_argument("--overwrite", action="store_true", help="redo a folder made with other settings")
    add_json_flag(a)
    a.set_defaults(func=run_attempts)


def run_info(args: argparse.Namespace) -> int:
    from cadgrasp.data.info import InfoConfig, dataset_info, info_table

    cfg = config_from_args(InfoConfig, args)
    report = dataset_info(dataset_folder(args.dir), cfg)
    if args.json:
        print_json(report)
    else:
        print(info_table(report))
    return 0


def run_prepare(args: argparse.Namespace) -> int:
    import contextlib

    from cadgrasp.data.prepare import prepare_dataset

    executor = executor_from_args(args)
    with contextlib.ExitStack() as stack:

        def bar(step: str):
            return stack.enter_context(progress_bar(0, step, enabled=not args.json, unit="scene"))

        out = prepare_dataset(dataset_folder(args.dir), args.views, args.device, progress=bar, executor=executor)
    if args.json:
        print_json(out.to_dict())
        return 0
    r, g, i = out.render, out.graspness, out.ibs
    print(f"{args.dir}: ready for training and the benchmarks")
    per_scene = out.configs["render"].views
    print(f"  views: {r['views_written']} rendered, {r['views_skipped']} up to date ({per_scene} per scene)")
    print(f"  graspness labels: {g['views_labelled']} views labelled, {g['views_skipped']} up to date")
    print(
        f"  IBS labels: {i['ibs_written']} written, {i['scenes_skipped']} scenes already done, "
        f"{i['scenes_without_grasps']} scenes without grasps"
    )
    return 0


def run_graspness(args: argparse.Namespace) -> int:
    from cadgrasp.data.graspness import compute_dataset_graspness

    executor = executor_from_args(args)
    with progress_bar(0, "graspness", enabled=not args.json, unit="scene") as bar:
        out = compute_dataset_graspness(dataset_folder(args.dir), bar, overwrite=args.overwrite, executor=executor)
    if args.json:
        print_json(out)
    else:
        print(f"graspness labels: {out['views_labelled']} views labelled, {out['views_skipped']} up to date")
    return 0


def run_ibs_filter(args: argparse.Namespace) -> int:
    from cadgrasp.data.ibs_filter import filter_dataset

    with progress_bar(0, "ibs-filter", enabled=not args.json, unit="scene") as bar:
        out = filter_dataset(dataset_folder(args.dir), progress=bar)
    if args.json:
        print_json(out)
    else:
        print(
            f"{out['after']} of {out['before']} grasps in {out['scenes']} scenes kept; {out['ibs_rejected']} dropped "
            "(their IBS fails the force-closure filter)"
        )
    return 0


def run_merge(args: argparse.Namespace) -> int:
    from cadgrasp.data.merge import merge_synth

    out = merge_synth(dataset_folder(args.src), dataset_folder(args.dest), dry_run=args.dry_run)
    if args.json:
        print_json(out)
        return 0
    verb = "would merge" if args.dry_run else "merged"
    names = ", ".join(out["merged"]) or "-"
    print(
        f"{verb} {len(out['merged'])} scenes ({out['kept']} grasps) into {args.dest}: {names}; "
        f"{len(out['already'])} already there; {out['grasps']} grasps in {args.dest} after the merge"
    )
    for scene, why in out["refused"].items():
        print(f"  not merged: {scene}: {why}")
    return 0


def run_repair(args: argparse.Namespace) -> int:
    from cadgrasp.data.repair import repair_dataset

    if args.workers < 1:
        raise SystemExit(f"--workers must be >= 1 (got {args.workers})")
    with progress_bar(0, "repair", enabled=not args.json, unit="scene") as bar:
        out = repair_dataset(dataset_folder(args.dir), progress=bar, workers=args.workers)
    if args.json:
        print_json(out)
    else:
        print(
            f"{out['after']} of {out['before']} grasps in {out['scenes']} scenes kept: {out['kept_as_is']} as they "
            f"were, {out['refined_kept']} refined; dropped: {out['rejected']} ({out['cpu_s']} CPU s)"
        )
    return 0


def run_attempts(args: argparse.Namespace) -> int:
    from cadgrasp.data.attempts import AttemptsConfig, make_attempts
    from cadgrasp.data.executor import make_executor

    cfg = config_from_args(AttemptsConfig, args)
    executor = make_executor(workers=args.workers) if args.workers > 1 else None
    with progress_bar(0, "attempts", enabled=not args.json, unit="scene") as bar:
        s = make_attempts(dataset_folder(args.dir), cfg, args.scenes, bar, args.overwrite, executor)
    if args.json:
        print_json(s)
        return 0
    rate = "-" if s["strict_rate"] is None else f"{s['strict_rate']:.1%}"
    print(
        f"attempts: {s['attempts']} of {s['ibs']} IBS in {s['scenes']} scenes ({s['scenes_done']} made now, "
        f"{s['scenes_skipped']} already done) in {s['wall_s']:.0f} s; strict success {rate} of the attempts"
    )
    return 0
