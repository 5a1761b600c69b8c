"""``cadgrasp ibs DIR`` computes sparse IBS labels for every stored grasp; ``cadgrasp ibs show`` draws one.

DIR is the dataset folder (``docs/formats.md``): DIR/<scene>.json, DIR/grasps/<scene>.npz and
DIR/views/<scene>/view_XXXX.npz -> DIR/ibs/<scene>.npz, with the job's manifest and config in DIR/ibs/.
"""

import argparse
import sys

from cadgrasp.cli._common import add_json_flag, print_json, progress_bar


def add_parser(sub: argparse._SubParsersAction) -> None:
    from cadgrasp.data.ibs_labels import IBSDatasetConfig

    d = IBSDatasetConfig()
    p = sub.add_parser("ibs", help="sparse IBS labels (compute, show)", description=__doc__)
    s = p.add_subparsers(dest="ibs_command", required=True)
    c = s.add_parser("compute", help="labels for every grasp of every scene in DIR (resumable)")
    c.add_argument("dir", help="the dataset folder (scenes and DIR/grasps/)")
    c.add_argument(
        "--views", default=d.views, help="'all' or a comma list of view indices: store visibility flags (default none)"
    )
    res = d.labels.grid.resolution
    c.add_argument("--resolution", type=int, default=res, help=f"IBS grid voxels per axis (default {res})")
    c.add_argument("--seed", type=int, default=d.seed, help=f"seed of the view clouds (default {d.seed})")
    c.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    c.add_argument(
        "--overwrite", action="store_true", help="recompute every scene even if DIR/ibs was made with other options"
    )
    add_json_flag(c)
    c.set_defaults(func=run_compute)
    w = s.add_parser("show", help="picture of one IBS with the scene cloud and the hand (.png or .html)")
    w.add_argument("dir", help="the dataset folder")
    w.add_argument("--scene", default=None, help="scene file stem (default: the first with IBS)")
    w.add_argument("--grasp", type=int, default=0, help="grasp index in the scene's IBS file (default 0)")
    w.add_argument("--out", required=True, help="picture file, .png or .html")
    w.set_defaults(func=run_show)


def normalize_argv(argv: list[str]) -> list[str]:
    """``cadgrasp ibs DIR ...`` is short for ``cadgrasp ibs compute DIR ...``."""
    if len(argv) >= 2 and argv[0] == "ibs" and argv[1] not in ("compute", "show", "-h", "--help"):
        return ["ibs", "compute", *argv[1:]]
    return argv


def run_compute(args: argparse.Namespace) -> int:
    from cadgrasp.cli._common import check_device
    from cadgrasp.data.ibs_labels import IBSDatasetConfig, compute_dataset_ibs

    device = check_device(args.device)
    cfg = IBSDatasetConfig(views=args.views, seed=args.seed).with_resolution(args.resolution)
    with progress_bar(0, "IBS", enabled=not args.json, unit="scene") as bar:
        s = compute_dataset_ibs(args.dir, cfg, device, progress=bar, overwrite=args.overwrite)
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
    from pathlib import Path

    from cadgrasp.data.layout import DatasetLayout
    from cadgrasp.errors import CadGraspError
    from cadgrasp.formats import load_grasps, load_scene
    from cadgrasp.formats.ibs import load_ibs
    from cadgrasp.formats.views import load_view
    from cadgrasp.ibs.ranking import force_closure_score
    from cadgrasp.ibs.scene_points import ScenePoints
    from cadgrasp.ibs.viz import layers, render_html, render_png
    from cadgrasp.rendering.pointcloud import view_to_observation

    layout = DatasetLayout(Path(args.dir))
    files = layout.list_ibs()
    if not files:
        raise CadGraspError(f"{layout.ibs_dir} holds no IBS files; run `cadgrasp ibs {layout.root}` first")
    f = layout.ibs(args.scene) if args.scene else files[0]
    items, _, _ = load_ibs(f)
    if not 0 <= args.grasp < len(items):
        raise CadGraspError(f"--grasp {args.grasp} out of range: {f.name} holds {len(items)} IBS")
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
    print(out, file=sys.stdout)
    return 0
