"""``cadgrasp scenes generate|render|show``: cluttered scenes and their single-view observations.

``generate DIR`` and ``render DIR`` take the dataset folder (``docs/formats.md``) as their positional
argument; ``show SCENE.json`` takes one scene file. Flags and defaults come from the jobs' configs
(GenerateConfig, RenderConfig in cadgrasp.data); each job writes its resolved config beside its outputs
(``DIR/generate-<density>.config.json``, one generate job per density, and ``DIR/views/config.json``).
"""

import argparse

from cadgrasp.cli._common import (
    add_json_flag,
    add_ray_flag,
    dataset_folder,
    executor_from_args,
    int_at_least,
    print_json,
    progress_bar,
)
from cadgrasp.cli._config_args import add_config_arguments, config_from_args

OVERWRITE_HELP = "recompute every scene even if the folder holds outputs made with other settings (default: refuse)"


def add_parser(sub: argparse._SubParsersAction) -> None:
    # Only the config dataclasses are needed to build the flags; the jobs are imported when they run.
    from cadgrasp.data.generate import GenerateConfig
    from cadgrasp.data.render import RenderConfig
    from cadgrasp.scenes.generate import DENSITIES

    p = sub.add_parser("scenes", help="generate, render and show cluttered scenes", description=__doc__)
    s = p.add_subparsers(dest="scenes_command", required=True, metavar="{generate,render,show}")
    g = s.add_parser(
        "generate", help="drop and settle objects into scene files of a dataset folder (resumable)", description=__doc__
    )
    g.add_argument("dir", metavar="DIR", help="the dataset folder to write the scene files into (created if missing)")
    add_config_arguments(
        g,
        GenerateConfig,
        include=["density", "objects", "seed", "split", "unit_scale", "group"],
        choices={"density": list(DENSITIES), "split": ["train", "test", "all"]},
    )
    g.add_argument(
        "--count",
        type=int_at_least(1),
        required=True,
        help="scenes <density>_00000 .. count-1, or <group>_<density>_00000 .. with --group (a larger count with the "
        "same settings extends a set) (required)",
    )
    g.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    add_ray_flag(g)
    add_json_flag(g)
    g.set_defaults(func=run_generate)

    r = s.add_parser(
        "render", help="render depth views of every scene of a dataset folder (resumable)", description=__doc__
    )
    r.add_argument("dir", metavar="DIR", help="the dataset folder (scene files; views go to DIR/views/)")
    add_config_arguments(r, RenderConfig, choices={"backend": ["auto", "gl", "raycast"]})
    r.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    add_ray_flag(r)
    add_json_flag(r)
    r.set_defaults(func=run_render)

    w = s.add_parser("show", help="picture of a scene: colour, depth and point cloud", description=__doc__)
    w.add_argument("scene", metavar="SCENE.json", help="a scene file")
    w.add_argument(
        "--view", type=int_at_least(0), default=0, help="view index, the pose `scenes render` draws for it (default: 0)"
    )
    add_config_arguments(w, RenderConfig, include=["seed", "backend"], choices={"backend": ["auto", "gl", "raycast"]})
    w.add_argument("--out", required=True, help="picture file, .png (required)")
    add_json_flag(w)
    w.set_defaults(func=run_show)


def run_generate(args: argparse.Namespace) -> int:
    from cadgrasp.data.generate import GenerateConfig, generate_scenes

    cfg = config_from_args(GenerateConfig, args)
    executor = executor_from_args(args)
    quiet = args.json
    # The mesh bar shows only for a folder of the user's meshes (prepared before the first scene).
    with (
        progress_bar(args.count, f"{cfg.density} scenes", enabled=not quiet, unit="scene") as bar,
        progress_bar(0, "preparing meshes", enabled=not quiet, unit="mesh") as mesh_bar,
    ):
        summary = generate_scenes(
            args.dir,
            cfg.density,
            cfg.objects,
            args.count,
            cfg.seed,
            cfg.split,
            progress=bar,
            overwrite=args.overwrite,
            prepare_progress=mesh_bar,
            executor=executor,
            unit_scale=cfg.unit_scale,
            group=cfg.group,
        )
    if args.json:
        print_json(summary)
    else:
        print(
            f"{summary['n_scenes']} {cfg.density} scenes in {args.dir} (generated {summary['generated']}, "
            f"skipped {summary['skipped']}, {summary['wall_s']:.1f} s); objects per scene: "
            f"{summary['object_count_histogram']}"
        )
    return 0


def run_render(args: argparse.Namespace) -> int:
    from cadgrasp.data.render import RenderConfig, render_scenes

    cfg = config_from_args(RenderConfig, args)
    folder = dataset_folder(args.dir)
    executor = executor_from_args(args)
    with progress_bar(0, "rendering", enabled=not args.json, unit="scene") as bar:
        s = render_scenes(folder, cfg, progress=bar, overwrite=args.overwrite, executor=executor)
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

    from cadgrasp.data.render import RenderConfig, view_pose
    from cadgrasp.formats import load_scene
    from cadgrasp.rendering.picture import scene_picture

    cfg = config_from_args(RenderConfig, args)
    scene = load_scene(args.scene)
    T = view_pose(Path(args.scene).stem, args.view, cfg.seed)
    out = scene_picture(scene, T, args.out, backend=cfg.backend)
    if args.json:
        print_json({"out": str(out), "scene": str(args.scene), "view": args.view, "seed": cfg.seed})
    else:
        print(out)
    return 0
