"""``cadgrasp synth DIR``: synthesize, simulate and keep grasps for every object of every scene in DIR.

DIR is the dataset folder (``docs/formats.md``): writes DIR/grasps/<scene>.npz (validated grasps with their
grasp point and verdicts) with the job's manifest and resolved config (DIR/grasps/config.json), then
graspness labels DIR/graspness/<scene>/view_XXXX.npz for the scenes' rendered views (if any). Every later
job (``cadgrasp ibs label DIR``, ``bench oracle``) finds the grasps there. Resumable: rerun the same command after
an interruption. ``--preset quick`` is a smoke run (one short round per object); flags override a preset.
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
from cadgrasp.cli._config_args import add_config_arguments, add_preset_argument, config_from_args


def add_parser(sub: argparse._SubParsersAction) -> None:
    # Only the config dataclasses are needed to build the flags; the job is imported when it runs.
    from cadgrasp.data.synth import SYNTH_PRESETS, SynthRequest
    from cadgrasp.synthesis.synthesizer import SynthConfig

    p = sub.add_parser("synth", help="grasp-data synthesis: validated grasps and graspness labels", description=__doc__)
    p.add_argument("dir", metavar="DIR", help="the dataset folder (scene files from `cadgrasp scenes generate DIR`)")
    add_preset_argument(
        p,
        SYNTH_PRESETS,
        default="default",
        help="named synthesis request (cadgrasp.data.synth.SYNTH_PRESETS): " + _preset_help(SYNTH_PRESETS),
    )
    add_config_arguments(
        p,
        SynthRequest,
        exclude=["synth", "validation", "ibs_check"],
        types_={k: int_at_least(1) for k in ("grasps_per_object", "batch", "max_rounds")},
    )
    add_config_arguments(p, SynthConfig, include=["iterations"], helps={"iterations": "optimizer steps per round"})
    p.add_argument(
        "--device",
        type=device_name,
        default="cpu",
        help="cpu or cuda[:N] for the optimization; simulation runs on the CPU (default: cpu)",
    )
    p.add_argument(
        "--workers",
        type=int_at_least(1),
        default=None,
        help="processes, one scene each (default: every core on cpu, 1 on cuda)",
    )
    p.add_argument(
        "--no-ibs-check",
        action="store_true",
        help="keep grasps whose IBS fails the force-closure filter (cadgrasp.data.ibs_check; default: drop them)",
    )
    p.add_argument("--no-graspness", action="store_true", help="skip graspness labels of rendered views (default: off)")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="recompute every scene even if DIR/grasps was made with other settings (default: refuse)",
    )
    p.add_argument(
        "--grow",
        action="store_true",
        help="grow a finished folder: with more --grasps-per-object or --max-rounds than DIR/grasps was made with, "
        "keep its finished scenes (their grasps are among what the new settings keep) and make the others with "
        "the new settings (default: refuse other settings)",
    )
    add_ray_flag(p)
    add_json_flag(p)
    p.set_defaults(func=run)


def _preset_help(presets: dict) -> str:
    """Each preset as its differences from the dataclass defaults: ``quick = batch 8, ...``."""
    from cadgrasp.configs import config_to_dict

    def flat(d: dict, pre: str = "") -> dict:
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{pre}{k}.") if isinstance(v, dict) else {pre + k: v})
        return out

    parts = []
    for name, cfg in presets.items():
        base, mine = flat(config_to_dict(type(cfg)())), flat(config_to_dict(cfg))
        diff = [f"{k.split('.')[-1].replace('_', '-')} {v}" for k, v in mine.items() if base.get(k) != v]
        parts.append(f"{name} = {', '.join(diff) or 'the defaults below'}")
    return "; ".join(parts)


def request_from_args(args: argparse.Namespace):
    """The resolved :class:`~cadgrasp.data.synth.SynthRequest`: the preset, then the flags given."""
    from dataclasses import replace

    from cadgrasp.data.synth import SYNTH_PRESETS, SynthRequest
    from cadgrasp.synthesis.synthesizer import SynthConfig

    base = SYNTH_PRESETS[args.preset]
    synth = config_from_args(SynthConfig, args, base=base.synth)
    check = replace(base.ibs_check, require=False) if getattr(args, "no_ibs_check", False) else base.ibs_check
    return config_from_args(SynthRequest, args, base=base, synth=synth, ibs_check=check)


def run(args: argparse.Namespace) -> int:
    import contextlib
    import os

    from cadgrasp.data.layout import DatasetLayout
    from cadgrasp.data.synth import synthesize_dataset

    req = request_from_args(args)
    folder = dataset_folder(args.dir)
    device = args.device
    workers = args.workers or (os.cpu_count() or 1 if device == "cpu" else 1)
    ray = executor_from_args(args) if args.ray is not None else None  # --workers is for local processes
    if ray is not None:
        from cadgrasp.data.executor import require_cpu_device

        require_cpu_device(ray, device)  # before Ray starts
    with ray or contextlib.nullcontext():  # one Ray connection for both jobs
        with progress_bar(0, "synth", enabled=not args.json, unit="scene") as bar:
            s = synthesize_dataset(
                folder,
                req,
                device=device,
                progress=bar,
                workers=workers,
                overwrite=args.overwrite,
                executor=ray,
                grow=args.grow,
            )
        out = {"grasps": s}
        layout = DatasetLayout(folder)
        if not args.no_graspness and any(layout.list_views(n) for n in layout.scene_names()):
            from cadgrasp.data.graspness import compute_dataset_graspness

            with progress_bar(0, "graspness", enabled=not args.json, unit="scene") as bar:
                out["graspness"] = compute_dataset_graspness(
                    folder, progress=bar, overwrite=args.overwrite, executor=ray
                )
        where = f"Ray ({ray.workers} CPUs)" if ray is not None else f"{workers} workers"
    if args.json:
        print_json(out)
        return 0
    rej = ", ".join(f"{k} {v}" for k, v in s["rejected"].items() if v)
    print(
        f"{s['kept']} {req.hand} grasps kept in {s['out']}; {s['validated']} of {s['candidates']} candidates "
        f"validated ({s['success_fraction']:.0%} of those tested; rejected: {rej or 'none'}; "
        f"{s['skipped']} not tested, their object already had enough); {s['strict_success']} kept ones also "
        f"pass strict mode; {s.get('ibs_rejected', 0)} dropped by the IBS force-closure filter"
    )
    print(
        f"  {s['scenes']} scenes ({s['scenes_skipped']} already done), {s['objects']} objects; optimize "
        f"{s['optimize_s']:.0f} s, simulate {s['simulate_s']:.0f} s, IBS check {s['ibs_check_s']:.0f} s "
        f"(summed over {where}) on {device}; {s['kept_per_cpu_hour']:.0f} kept per worker-hour of wall; "
        f"this run: {s['wall_s']:.0f} s wall"
    )
    if s.get("kept_per_process_cpu_hour") is not None:
        print(
            f"  {s['cpu_s']:.0f} CPU seconds over the {s['cpu_s_scenes']} scenes that record them: "
            f"{s['validated_per_process_cpu_hour']:.0f} validated and {s['kept_per_process_cpu_hour']:.0f} kept "
            "per CPU-hour"
        )
    if "graspness" in out:
        g = out["graspness"]
        print(f"  graspness labels: {g['views_labelled']} views labelled, {g['views_skipped']} up to date")
    return 0
