"""``cadgrasp scenes generate|render|show``: cluttered scenes and their single-view observations."""

import argparse

from cadgrasp.cli._common import add_json_flag, print_json, progress_bar

OVERWRITE_HELP = "recompute every scene even if the folder holds outputs made with other options (default: refuse)"


def _size(s: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in s.lower().split("x"))
        if w < 8 or h < 8:
            raise ValueError
        return w, h
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 640x480, got {s!r}") from None


def add_parser(sub: argparse._SubParsersAction) -> None:
    from cadgrasp.data.generate import GenerateConfig
    from cadgrasp.data.render import RenderConfig

    gd, rd = GenerateConfig(), RenderConfig()
    p = sub.add_parser("scenes", help="generate, render and show cluttered scenes", description=__doc__)
    s = p.add_subparsers(dest="scenes_command", required=True)
    g = s.add_parser("generate", help="drop and settle objects into scene files (resumable)")
    g.add_argument("--density", choices=["dense", "random", "loose"], required=True)
    g.add_argument(
        "--objects", default=gd.objects, help=f"primitives | random_urdfs | a folder of meshes (default {gd.objects})"
    )
    g.add_argument("--count", type=int, required=True, help="scenes 0..count-1 (a larger count extends a set)")
    g.add_argument("--seed", type=int, default=gd.seed, help=f"run seed (default {gd.seed})")
    g.add_argument(
        "--split", choices=["train", "test", "all"], default=gd.split, help=f"object split (default {gd.split})"
    )
    g.add_argument("--out", required=True, help="the dataset folder to write the scene files into")
    g.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    add_json_flag(g)
    g.set_defaults(func=run_generate)
    r = s.add_parser("render", help="render depth views of every scene in a dataset folder (resumable)")
    r.add_argument("dir", help="the dataset folder (scene files; views go to DIR/views/)")
    r.add_argument("--views", type=int, default=rd.views, help=f"views per scene (default {rd.views})")
    w0, h0 = rd.size
    r.add_argument("--size", type=_size, default=rd.size, help=f"image size WxH (default {w0}x{h0})")
    r.add_argument("--backend", choices=["auto", "gl", "raycast"], default=rd.backend, help=f"default {rd.backend}")
    r.add_argument("--noise", action="store_true", help="add the depth-noise model (off by default)")
    r.add_argument("--seed", type=int, default=rd.seed, help=f"run seed of poses and noise (default {rd.seed})")
    r.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    add_json_flag(r)
    r.set_defaults(func=run_render)
    w = s.add_parser("show", help="picture of a scene: colour, depth and point cloud")
    w.add_argument("scene", help="a scene file")
    w.add_argument("--view", type=int, default=0, help="view index, as `scenes render` draws it (default 0)")
    w.add_argument("--seed", type=int, default=rd.seed, help=f"render seed (default {rd.seed})")
    w.add_argument("--out", required=True, help="picture file (.png)")
    w.add_argument("--backend", choices=["auto", "gl", "raycast"], default="auto", help="default auto")
    w.set_defaults(func=run_show)


def run_generate(args: argparse.Namespace) -> int:
    from cadgrasp.data.generate import generate_scenes

    with progress_bar(args.count, f"{args.density} scenes", enabled=not args.json, unit="scene") as bar:
        summary = generate_scenes(
            args.out,
            args.density,
            args.objects,
            args.count,
            args.seed,
            args.split,
            progress=bar,
            overwrite=args.overwrite,
        )
    if args.json:
        print_json(summary)
    else:
        print(
            f"{summary['n_scenes']} {args.density} scenes in {args.out} (generated {summary['generated']}, "
            f"skipped {summary['skipped']}, {summary['wall_s']:.1f} s); objects per scene: "
            f"{summary['object_count_histogram']}"
        )
    return 0


def run_render(args: argparse.Namespace) -> int:
    from cadgrasp.data.render import RenderConfig, render_scenes

    cfg = RenderConfig(args.views, tuple(args.size), args.backend, args.noise, args.seed)
    with progress_bar(0, "rendering", enabled=not args.json, unit="scene") as bar:
        s = render_scenes(args.dir, cfg, progress=bar, overwrite=args.overwrite)
    if args.json:
        print_json(s)
    else:
        print(
            f"{s['views_written']} views written, {s['views_skipped']} already there, {s['scenes']} scenes, "
            f"backend {s['backend']}, {s['wall_s']:.1f} s -> {s['out']}"
        )
    return 0


def run_show(args: argparse.Namespace) -> int:
    from pathlib import Path

    from cadgrasp.data.render import view_pose
    from cadgrasp.formats import load_scene
    from cadgrasp.rendering.picture import scene_picture

    scene = load_scene(args.scene)
    T = view_pose(Path(args.scene).stem, args.view, args.seed)
    print(scene_picture(scene, T, args.out, backend=args.backend))
    return 0
