"""``cadgrasp bench eval``: measured throughput; prints configuration and device."""

import argparse

from cadgrasp.cli._common import add_json_flag, check_device, hand_name, print_json


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks (print configuration and device)", description=__doc__)
    s = p.add_subparsers(dest="bench_command", required=True)
    ep = s.add_parser("eval", help="evaluator throughput in grasp trials per hour")
    ep.add_argument("--hand", default="leap", type=hand_name, help="any registered hand (default: leap)")
    ep.add_argument("--objects", type=int, default=10)
    ep.add_argument("--trials", type=int, default=40)
    ep.add_argument("--workers", type=int, default=None)
    ep.add_argument("--mode", choices=["protocol", "strict"], default="protocol")
    add_json_flag(ep)
    ep.set_defaults(func=run_eval)
    sp = s.add_parser("scenes", help="scene generation (scenes/min) and rendering + point clouds (views/s)")
    sp.add_argument("--objects", default="random_urdfs")
    sp.add_argument("--density", choices=["dense", "random", "loose"], default="dense")
    sp.add_argument("--count", type=int, default=10)
    sp.add_argument("--views", type=int, default=20, help="views per scene, for up to 3 scenes")
    sp.add_argument("--size", default="640x480")
    sp.add_argument("--backend", choices=["auto", "gl", "raycast"], default="auto")
    add_json_flag(sp)
    sp.set_defaults(func=run_scenes)
    ip = s.add_parser("ibs", help="IBS labels per second (40^3 grid by default)")
    ip.add_argument("--grasps", type=int, default=20)
    ip.add_argument("--device", default="cpu")
    ip.add_argument("--resolution", type=int, default=40)
    ip.add_argument("--backend", choices=["auto", "kdtree", "torch"], default="auto")
    add_json_flag(ip)
    ip.set_defaults(func=run_ibs)
    yp = s.add_parser("synth", help="grasp-data synthesis: validated grasps per hour, success fraction")
    yp.add_argument("--hand", default="leap", type=hand_name, help="any registered hand (default: leap)")
    yp.add_argument("--scenes", type=int, default=2, help="fresh scenes to generate (ignored with --folder)")
    yp.add_argument("--folder", default=None, help="use the scenes of this folder instead")
    yp.add_argument("--objects", default="random_urdfs")
    yp.add_argument("--density", choices=["dense", "random", "loose"], default="dense")
    yp.add_argument("--grasps-per-object", type=int, default=8)
    yp.add_argument("--batch", type=int, default=32)
    yp.add_argument("--max-rounds", type=int, default=1)
    yp.add_argument("--iterations", type=int, default=None)
    yp.add_argument("--workers", type=int, default=2)
    yp.add_argument("--device", default="cpu")
    add_json_flag(yp)
    yp.set_defaults(func=run_synth)
    op = s.add_parser("oracle", help="stage 2 from ground-truth IBS: success, penetration, time, ablations")
    op.add_argument(
        "--hand", default="leap", type=hand_name, help="any registered hand, optimized on the IBS (default: leap)"
    )
    op.add_argument("--scenes", required=True, help="dataset folder with grasps/<scene>.npz")
    op.add_argument("--particles", type=int, default=5, help="k particles per IBS (default: 5)")
    op.add_argument("--iterations", type=int, default=100, help="optimizer iterations (default: 100)")
    op.add_argument("--max-grasps", type=int, default=None, help="use at most this many grasps (default: all)")
    op.add_argument("--no-ablations", action="store_true", help="run only the full variant")
    op.add_argument("--invalid-ibs", action="store_true", help="also optimize IBS that fail the force-closure filter")
    op.add_argument(
        "--ibs-source",
        choices=["both", "complete", "observed"],
        default="both",
        help="cloud stage 2 reads the IBS against: the complete scene (oracle), one observed view, or both "
        "on the same grasps (default: both)",
    )
    op.add_argument(
        "--no-recovery", action="store_true", help="skip the distances to the thrown-away grasps (one more run)"
    )
    op.add_argument("--device", default="cpu", help="torch device, cpu or cuda[:N] (default: cpu)")
    add_json_flag(op)
    op.set_defaults(func=run_oracle)


def run_eval(args: argparse.Namespace) -> int:
    from cadgrasp.bench.evaluator_bench import bench_evaluator

    r = bench_evaluator(args.hand, args.objects, args.trials, args.workers, args.mode)
    if args.json:
        print_json(r)
        return 0
    c, d = r["config"], r["device"]
    print(
        f"evaluator benchmark: hand {c['hand']}, {c['n_objects']} objects, {c['trials']} trials, mode {c['mode']}, "
        f"{c['workers']} worker threads, dt {c['timestep_s'] * 1000:.2f} ms, {c['control_steps']} control steps"
    )
    print(f"device: {d['cpu']} ({d['cpu_count']} cores), mujoco {d['mujoco']}, torch {d['torch']}")
    print(
        f"  {r['s_per_trial'] * 1000:.1f} ms per trial -> {r['trials_per_hour']:.0f} trials/hour "
        f"(fully simulated {r['fully_simulated_fraction']:.0%}, success {r['success_rate']:.0%})"
    )
    return 0


def run_scenes(args: argparse.Namespace) -> int:
    from cadgrasp.bench.scenes_bench import bench_scenes
    from cadgrasp.cli.scenes import _size

    r = bench_scenes(args.objects, args.density, args.count, args.views, _size(args.size), args.backend)
    if args.json:
        print_json(r)
        return 0
    c, d = r["config"], r["device"]
    print(
        f"scenes benchmark: {c['scenes']} {c['density']} scenes of {c['objects']}; {c['views']} views "
        f"{c['size'][0]}x{c['size'][1]}, backend {c['backend']}, {c['n_points']} points per cloud"
    )
    print(f"device: {d['cpu']} ({d['cpu_count']} cores), mujoco {d['mujoco']}")
    print(f"  generation + settling: {r['scenes_per_minute']:.1f} scenes/min ({r['mean_objects']:.1f} objects each)")
    print(
        f"  render + point cloud:  {r['views_per_second']:.1f} views/s "
        f"(render {r['render_ms']:.1f} ms, cloud {r['cloud_ms']:.1f} ms)"
    )
    return 0


def run_ibs(args: argparse.Namespace) -> int:
    from cadgrasp.bench.ibs_bench import bench_ibs

    r = bench_ibs(args.grasps, args.device, args.resolution, args.backend)
    if args.json:
        print_json(r)
        return 0
    c, d = r["config"], r["device"]
    print(
        f"IBS benchmark: {c['grasps']} LEAP grasps in a {c['scene_objects']}-object scene, {c['resolution']}^3 grid "
        f"({c['voxel_mm']:.1f} mm), nearest neighbours {c['nn_backend']}, device {c['device']}"
    )
    print(f"device: {d['cpu']} ({d['cpu_count']} cores){', ' + d['gpu'] if 'gpu' in d else ''}, torch {d['torch']}")
    print(
        f"  {r['labels_per_second']:.2f} labels/s ({r['ms_per_label']:.0f} ms each; setup {r['setup_s']:.1f} s "
        f"per scene); mean surface voxels {r['mean_occupied_voxels']:.0f}"
    )
    return 0


def run_oracle(args: argparse.Namespace) -> int:
    from cadgrasp.bench.oracle import bench_oracle

    r = bench_oracle(
        args.hand,
        args.scenes,
        args.particles,
        args.iterations,
        not args.no_ablations,
        args.max_grasps,
        check_device(args.device),
        recovery=not args.no_recovery,
        include_invalid_ibs=args.invalid_ibs,
        ibs_sources=("complete", "observed") if args.ibs_source == "both" else (args.ibs_source,),
    )
    if args.json:
        print_json(r)
        return 0
    c, d = r["config"], r["device"]
    invalid = "included" if c["include_invalid_ibs"] else f"{c['invalid_ibs']} skipped"
    print(
        f"oracle benchmark: hand {c['hand']} on {c['ibs_hand']} IBS, {c['grasps']} grasps from {c['scenes']}, "
        f"k = {c['particles']}, {c['iterations']} iterations, {c['ibs']}; IBS failing the force-closure "
        f"filter: {invalid}"
    )
    print(f"device: {d['cpu']} ({d['cpu_count']} cores), torch {d['torch']}, {c['device']}")
    ref = r["reference_penetration_mm"]
    print(f"  the original grasps penetrate mean {ref['mean']:.1f} / max {ref['max']:.1f} mm")
    for source, block in r["ibs_source"].items():
        print(
            f"  ibs_source {source} ({block['invalid_ibs_among_grasps']} of the grasps' IBS fail its "
            "force-closure filter):"
        )
        for name, v in block["results"].items():
            p = v["penetration_mm"]
            print(
                f"    {name:17s} success protocol {v['success_protocol']:.0%}, strict {v['success_strict']:.0%}; "
                f"penetration mean {p['mean']:.1f} / max {p['max']:.1f} mm ({p['fraction_over_2mm']:.0%} > 2 mm); "
                f"{v['seconds_per_grasp_batched']:.2f} s/grasp batched, {v['seconds_single_ibs']:.2f} s single"
            )
    rec = r["recovery"]
    if rec and "skipped" in rec:
        print(f"  recovery: skipped ({rec['skipped']})")
    elif rec:
        print(
            "  recovery of the thrown-away grasps (median wrist error; share within 1 cm; all fingertips within 5 mm):"
        )
        rows = {f"labelled_ibs {s}": v for s, v in rec["labelled_ibs"].items()} | {
            "determined_ibs": rec["determined_ibs"]
        }
        for name, v in rows.items():
            print(
                f"    from {name:22s} wrist {v['wrist_cm_median']:.2f} cm / {v['wrist_deg_median']:.1f} deg "
                f"({v['fraction_wrist_within_1cm']:.0%} within 1 cm), fingertips median "
                f"{v['fingertip_mm_median']:.1f} mm ({v['fraction_all_fingertips_within_5mm']:.0%} all within 5 mm)"
                + (
                    f"; success protocol {v['success_protocol']:.0%}, strict {v['success_strict']:.0%}"
                    if "success_protocol" in v
                    else ""
                )
            )
    return 0


def run_synth(args: argparse.Namespace) -> int:
    from cadgrasp.bench.synth_bench import bench_synth

    r = bench_synth(
        args.hand,
        args.scenes,
        args.objects,
        args.density,
        args.grasps_per_object,
        args.batch,
        args.max_rounds,
        args.iterations,
        args.workers,
        check_device(args.device),
        args.folder,
    )
    if args.json:
        print_json(r)
        return 0
    c, d = r["config"], r["device"]
    print(
        f"synthesis benchmark: hand {c['hand']}, {c['scenes']} {c['density']} scenes of {c['objects']}, "
        f"{c['batch']} candidates x {c['max_rounds']} round(s) per object, {c['iterations']} iterations, "
        f"keep <= {c['grasps_per_object']} per object, {c['workers']} worker processes"
    )
    print(f"device: {d['cpu']} ({d['cpu_count']} cores), torch {d['torch']}, mujoco {d['mujoco']}, {d['device']}")
    rej = ", ".join(f"{k} {v}" for k, v in r["rejected"].items() if v)
    print(
        f"  {r['validated']} validated of {r['candidates']} candidates ({r['success_fraction']:.0%}; rejected: {rej}); "
        f"{r['strict_success']} also pass strict mode; {r['objects_with_a_grasp']}/{r['objects_total']} objects"
    )
    print(
        f"  {r['wall_s']:.0f} s wall -> {r['validated_per_hour']:.0f} validated grasps/hour "
        f"({r['candidates_per_hour']:.0f} candidates/hour); summed: optimize {r['optimize_s_total']:.0f} s, "
        f"simulate {r['simulate_s_total']:.0f} s"
    )
    print(f"  re-evaluation agreement: {r['reevaluation_agreement']:.1%} of {r['reevaluated']} kept grasps")
    return 0
