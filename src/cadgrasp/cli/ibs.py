"""``cadgrasp ibs label DIR`` computes sparse IBS labels for every stored grasp; ``cadgrasp ibs show DIR`` draws one.

DIR is the dataset folder (``docs/formats.md``): DIR/<scene>.json, DIR/grasps/<scene>.npz and
DIR/views/<scene>/view_XXXX.npz -> DIR/ibs/<scene>.npz, with the job's manifest and resolved config in
DIR/ibs/. ``--scene`` is a scene name (the file stem inside DIR, e.g. dense_00001), as in every dataset
command. The earlier forms ``cadgrasp ibs DIR`` and ``cadgrasp ibs DIR show`` still work for one release, with a
deprecation line (``cli.main.current_grammar``).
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
    # Only the config dataclasses are needed to build the flags; the job is imported when it runs.
    from cadgrasp.data.ibs_labels import IBSDatasetConfig
    from cadgrasp.ibs.grid import IBSGrid

    p = sub.add_parser(
        "ibs", help="sparse IBS labels of a dataset (resumable); `ibs show DIR` draws one", description=__doc__
    )
    s = p.add_subparsers(dest="ibs_command", required=True, metavar="{label,show}")
    lb = s.add_parser("label", help="IBS labels of every stored grasp of DIR (resumable)", description=__doc__)
    lb.add_argument("dir", metavar="DIR", help="the dataset folder (scene files and DIR/grasps/ from `cadgrasp synth`)")
    add_config_arguments(lb, IBSDatasetConfig, include=["views", "seed"])
    add_config_arguments(
        lb, IBSGrid, include=["resolution"], helps={"resolution": "IBS grid voxels per axis"}, defaults=_grid()
    )
    lb.add_argument(
        "--device", type=device_name, default="cpu", help="cpu or cuda[:N] for the labelling (default: cpu)"
    )
    lb.add_argument(
        "--overwrite",
        action="store_true",
        help="recompute every scene even if DIR/ibs was made with other settings (default: refuse)",
    )
    add_ray_flag(lb)
    add_json_flag(lb)
    lb.set_defaults(func=run_compute)
    w = s.add_parser(
        "show", help="picture of one IBS with the scene cloud and the hand (.png or .html)", description=__doc__
    )
    w.add_argument("dir", metavar="DIR", help="the dataset folder with IBS labels (DIR/ibs/)")
    w.add_argument("--scene", default=None, help="scene name, a file stem in DIR (default: the first with IBS)")
    w.add_argument("--grasp", type=int_at_least(0), default=0, help="grasp index in the scene's IBS file (default: 0)")
    w.add_argument("--out", required=True, help="picture file, .png or .html (required)")
    add_json_flag(w)
    w.set_defaults(func=run_show)


def _grid():
    # The grid the IBS job uses by default (IBSDatasetConfig().labels.grid), whose resolution the help shows.
    from cadgrasp.data.ibs_labels import IBSDatasetConfig

    return IBSDatasetConfig().labels.grid


def config_from(args: argparse.Namespace):
    """The resolved :class:`~cadgrasp.data.ibs_labels.IBSDatasetConfig` from the flags given."""
    from dataclasses import replace

    from cadgrasp.data.ibs_labels import IBSDatasetConfig
    from cadgrasp.ibs.grid import IBSGrid

    d = IBSDatasetConfig()
    grid = config_from_args(IBSGrid, args, base=d.labels.grid)
    return config_from_args(IBSDatasetConfig, args, labels=replace(d.labels, grid=grid))


def run_compute(args: argparse.Namespace) -> int:
    from cadgrasp.data.ibs_labels import compute_dataset_ibs

    cfg = config_from(args)
    folder = dataset_folder(args.dir)
    executor = executor_from_args(args)
    with progress_bar(0, "IBS", enabled=not args.json, unit="scene") as bar:
        s = compute_dataset_ibs(folder, cfg, args.device, progress=bar, overwrite=args.overwrite, executor=executor)
    if args.json:
        print_json(s)
        return 0
    print(
        f"IBS labels in {s['out']}: {s['ibs_written']} written, {s['scenes_skipped']} scenes already done, "
        f"{s['scenes_without_grasps']} scenes without grasps; {s['wall_s']:.1f} s"
        + (f", {s['labels_per_second']:.2f} labels/s on {s['device']}" if s["labels_per_second"] else "")
    )
    if s["mean_occupied_voxels"] is not None:
        print(
            f"  mean voxels: surface {s['mean_occupied_voxels']:.0f}, other-finger {s['mean_other_voxels']:.1f}, "
            f"thumb {s['mean_thumb_voxels']:.1f}; with both contacts: {s['with_thumb_and_other_contact']:.0%}"
            + (f"; visible in views: {s['visible_fraction']:.0%}" if s["visible_fraction"] is not None else "")
        )
    return 0


def run_show(args: argparse.Namespace) -> int:
    from cadgrasp.data.layout import DatasetLayout
    from cadgrasp.errors import CadGraspError
    from cadgrasp.formats import load_grasps, load_scene
    from cadgrasp.formats.ibs import load_ibs
    from cadgrasp.formats.views import load_view
    from cadgrasp.ibs.ranking import force_closure_score
    from cadgrasp.ibs.scene_points import ScenePoints
    from cadgrasp.ibs.viz import layers, render_html, render_png
    from cadgrasp.rendering.pointcloud import view_to_observation

    layout = DatasetLayout(dataset_folder(args.dir))
    files = layout.list_ibs()
    if not files:
        raise CadGraspError(f"{layout.ibs_dir} holds no IBS files; make them with `cadgrasp ibs {layout.root}`")
    if args.scene is None:
        f = files[0]
    else:
        f = layout.ibs(args.scene)
        if not f.is_file():
            names = ", ".join(p.stem for p in files[:5]) + (", ..." if len(files) > 5 else "")
            raise CadGraspError(f"--scene {args.scene}: {f} does not exist; scenes with IBS: {names}")
    items, _, _ = load_ibs(f)
    if args.grasp >= len(items):
        raise CadGraspError(f"--grasp {args.grasp} out of range: {f.name} holds {len(items)} IBS (0..{len(items) - 1})")
    ibs = items[args.grasp]
    scene = load_scene(layout.scene(f.stem))
    gf = layout.find_grasps(f.stem)
    grasps = load_grasps(gf) if gf else None
    vfiles = layout.list_views(f.stem)
    if vfiles:
        cloud, what = view_to_observation(load_view(vfiles[0])).points_table, f"cloud of {vfiles[0].name}"
    else:
        cloud, what = ScenePoints(scene).scene_set(ibs.T_table_ibs[:2, 3]), "complete scene geometry"
    fc = force_closure_score(ibs, cloud)
    title = (
        f"{f.stem} grasp {ibs.grasp_index}: IBS {len(ibs.occupancy)} voxels, other {len(ibs.other)}, thumb "
        f"{len(ibs.thumb)}; force-closure Q = {fc.score:.2f}; scene = {what}"
    )
    lay = layers(ibs, cloud, grasps, ibs.grasp_index if ibs.grasp_index >= 0 else 0)
    out = render_html(lay, args.out, title) if args.out.endswith(".html") else render_png(lay, args.out, title=title)
    if args.json:
        print_json(
            {
                "out": str(out),
                "scene": f.stem,
                "grasp": args.grasp,
                "occupied_voxels": len(ibs.occupancy),
                "other_voxels": len(ibs.other),
                "thumb_voxels": len(ibs.thumb),
                "force_closure_score": float(fc.score),
                "cloud": what,
            }
        )
    else:
        print(out)
    return 0
