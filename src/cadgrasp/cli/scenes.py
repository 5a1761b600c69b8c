"""``cadgrasp scenes generate|render|show``: cluttered scenes and their single-view observations."""

import argparse

from cadgrasp.cli._common import add_json_flag, print_json


def _size(s: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in s.lower().split("x"))
        if w < 8 or h < 8:
            raise ValueError
        return w, h
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 640x480, got {s!r}") from None


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenes", help="generate, render and show cluttered scenes", description=__doc__)
    s = p.add_subparsers(dest="scenes_command", required=True)
    g = s.add_parser("generate", help="drop and settle objects into scene files (resumable)")
    g.add_argument("--density", choices=["dense", "random", "loose"], required=True)
    g.add_argument("--objects", default="primitives", help="primitives | random_urdfs | a folder of meshes")
    g.add_argument("--count", type=int, required=True)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--split", choices=["train", "test", "all"], default="train")
    g.add_argument("--out", required=True)
    add_json_flag(g)
    g.set_defaults(func=run_generate)
    r = s.add_parser("render", help="render depth views of every scene in a folder (resumable)")
    r.add_argument("dir")
    r.add_argument("--views", type=int, default=16)
    r.add_argument("--size", type=_size, default=(640, 480))
    r.add_argument("--backend", choices=["auto", "gl", "raycast"], default="auto")
    r.add_argument("--noise", action="store_true", help="add the depth-noise model (off by default)")
    r.add_argument("--seed", type=int, default=0)
    add_json_flag(r)
    r.set_defaults(func=run_render)
    w = s.add_parser("show", help="picture of a scene: colour, depth and point cloud")
    w.add_argument("scene")
    w.add_argument("--view", type=int, default=0)
    w.add_argument("--seed", type=int, default=0)
    w.add_argument("--out", required=True)
    w.add_argument("--backend", choices=["auto", "gl", "raycast"], default="auto")
    w.set_defaults(func=run_show)


def run_generate(args: argparse.Namespace) -> int:
    from cadgrasp.data.generate import generate_scenes

    m = generate_scenes(args.out, args.density, args.objects, args.count, args.seed, args.split, progress=not args.json)
    summary = {
        "out": args.out,
        "n_scenes": m["n_scenes"],
        "object_count_histogram": m["object_count_histogram"],
        **m["this_run"],
    }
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
    from cadgrasp.data.render import render_scenes

    s = render_scenes(args.dir, args.views, args.size, args.backend, args.noise, args.seed, progress=not args.json)
    if args.json:
        print_json(s)
    else:
        print(
            f"{s['views_written']} views written, {s['views_skipped']} already there, {s['scenes']} scenes, "
            f"backend {s['backend']}, {s['wall_s']:.1f} s -> {args.dir}/views/"
        )
    return 0


def run_show(args: argparse.Namespace) -> int:
    from cadgrasp.data.render import view_seed
    from cadgrasp.formats import load_scene
    from cadgrasp.rendering import sample_views
    from cadgrasp.rendering.picture import scene_picture

    scene = load_scene(args.scene)
    T = sample_views(args.view + 1, view_seed(scene.name, args.seed))[args.view]
    print(scene_picture(scene, T, args.out, backend=args.backend))
    return 0
