"""``cadgrasp bench eval|scenes|ibs|synth|oracle|critic|models|main|ablation|runtime``: measured speed and quality;
every report prints its configuration and device.

Each benchmark's settings are a config dataclass next to it (``cadgrasp.bench.*``: ``EvalBenchConfig``,
``ScenesBenchConfig``, ``IBSBenchConfig``, ``SynthBenchConfig``, ``OracleBenchConfig``), nesting the configs of
the jobs it measures (``EvalConfig``, ``GenerateConfig``, ``RenderConfig``, ``IBSLabelConfig``/``IBSGrid``,
``SynthRequest``/``SynthConfig``, ``PipelineConfig``/``OptimizerConfig``); the flags are generated from them,
so a benchmark measures the job with the job's own defaults.
"""

import argparse
from pathlib import Path

from cadgrasp.cli._common import add_json_flag, device_name, executor_from_args, int_at_least, print_json
from cadgrasp.cli._config_args import add_config_arguments, config_from_args
from cadgrasp.cli._stage2_args import add_stage2_arguments, optimizer_from_args

DATASET_HELP = "the dataset folder: scene files <scene>.json"


def add_parser(sub: argparse._SubParsersAction) -> None:
    from cadgrasp.bench.evaluator_bench import EvalBenchConfig
    from cadgrasp.bench.ibs_bench import NN_BACKENDS, IBSBenchConfig
    from cadgrasp.bench.models_bench import ModelsBenchConfig
    from cadgrasp.bench.oracle import OracleBenchConfig
    from cadgrasp.bench.scenes_bench import ScenesBenchConfig
    from cadgrasp.bench.synth_bench import SynthBenchConfig
    from cadgrasp.data.generate import GenerateConfig
    from cadgrasp.data.render import RenderConfig
    from cadgrasp.data.synth import SynthRequest
    from cadgrasp.ibs.grid import IBSGrid
    from cadgrasp.ibs.labels import IBSLabelConfig
    from cadgrasp.pipeline import PipelineConfig
    from cadgrasp.rendering import CloudConfig
    from cadgrasp.scenes.generate import DENSITIES
    from cadgrasp.sim_eval import EvalConfig
    from cadgrasp.sim_eval.config import MODES
    from cadgrasp.synthesis.synthesizer import SynthConfig

    p = sub.add_parser("bench", help="benchmarks (print configuration and device)", description=__doc__)
    s = p.add_subparsers(dest="bench_command", required=True)
    density = {"density": DENSITIES}
    backends = {"backend": ("auto", "gl", "raycast")}

    ep = s.add_parser("eval", help="evaluator throughput in grasp trials per hour")
    add_config_arguments(ep, EvalBenchConfig, exclude=["evaluator"])
    add_config_arguments(
        ep,
        EvalConfig,
        include=["mode", "n_workers"],
        rename={"n_workers": "workers"},
        choices={"mode": MODES},
        types_={"n_workers": int_at_least(1)},
    )
    add_json_flag(ep)
    ep.set_defaults(func=run_eval)

    d = ScenesBenchConfig()
    sp = s.add_parser("scenes", help="scene generation (scenes/min) and rendering + point clouds (views/s)")
    add_config_arguments(sp, ScenesBenchConfig, include=["count", "rendered_scenes"])
    add_config_arguments(
        sp, GenerateConfig, include=["objects", "density", "seed"], choices=density, defaults=d.generate
    )
    add_config_arguments(sp, RenderConfig, include=["views", "size", "backend"], choices=backends, defaults=d.render)
    add_config_arguments(sp, CloudConfig, include=["n_points"], rename={"n_points": "points"}, defaults=d.cloud)
    add_json_flag(sp)
    sp.set_defaults(func=run_scenes)

    ip = s.add_parser("ibs", help="IBS labels per second (40^3 grid by default)")
    add_config_arguments(ip, IBSBenchConfig, exclude=["labels"], choices=density)
    add_config_arguments(ip, IBSGrid, include=["resolution", "extent_m"])
    add_config_arguments(ip, IBSLabelConfig, include=["nn_backend", "refine"], choices={"nn_backend": NN_BACKENDS})
    add_json_flag(ip)
    ip.set_defaults(func=run_ibs)

    d = SynthBenchConfig()
    yp = s.add_parser("synth", help="grasp-data synthesis: validated grasps per hour, success fraction")
    yp.add_argument(
        "dir",
        nargs="?",
        type=Path,
        default=None,
        metavar="DIR",
        help=f"{DATASET_HELP}, whose scenes are used instead of fresh ones (default: none, fresh scenes)",
    )
    add_config_arguments(yp, SynthRequest, include=["hand", "grasps_per_object", "batch", "max_rounds", "seed"])
    add_config_arguments(yp, SynthConfig, include=["iterations"])
    add_config_arguments(yp, SynthBenchConfig, include=["num_scenes", "workers", "device"])
    add_config_arguments(
        yp,
        GenerateConfig,
        include=["objects", "density", "seed"],
        rename={"seed": "scene_seed"},
        choices=density,
        defaults=d.generate,
    )
    add_json_flag(yp)
    yp.set_defaults(func=run_synth)

    op = s.add_parser("oracle", help="stage 2 from ground-truth IBS: success, penetration, time, ablations")
    op.add_argument("dir", type=Path, metavar="DIR", help=f"{DATASET_HELP} and grasps/<scene>.npz (required)")
    add_config_arguments(
        op, OracleBenchConfig, exclude=["pipeline", "view"], rename={"include_invalid_ibs": "invalid_ibs"}
    )
    add_stage2_arguments(op, seed=True)
    add_config_arguments(op, PipelineConfig, include=["device", "critic", "critic_particles"])
    op.add_argument(
        "--ray",
        nargs="?",
        const="local",
        default=None,
        metavar="ADDRESS",
        help="run the simulations (grasp confirmation, evaluation of every variant) per scene as Ray tasks; the "
        "optimizer runs here. --ray alone: this machine's Ray (or a private one), --ray ADDRESS: that cluster "
        '(the optional extra: pip install -e ".[ray]"; docs/cluster.md); the same results (default: off)',
    )
    add_json_flag(op)
    op.set_defaults(func=run_oracle)

    from cadgrasp.bench.critic_bench import CriticBenchConfig

    cp = s.add_parser("critic", help="the grasp critic on held-out simulated attempts: AUC, calibration, choices")
    cp.add_argument(
        "dir", type=Path, metavar="DIR", help="a dataset folder with DIR/attempts/ (`cadgrasp data attempts`)"
    )
    add_config_arguments(cp, CriticBenchConfig, include=["model", "split", "sources"])
    cp.add_argument("--device", type=device_name, default="cpu", help="cpu or cuda[:N] (default: cpu)")
    add_json_flag(cp)
    cp.set_defaults(func=run_critic)

    mp = s.add_parser("models", help="stage-1 models (scene, wrist, IBS) vs non-learned baselines; speed per item")
    mp.add_argument(
        "dir", type=Path, metavar="DATA", help="dataset folder of held-out views with their labels (required)"
    )
    add_config_arguments(mp, ModelsBenchConfig, exclude=["k"], types_={"max_views": int_at_least(1)})
    mp.add_argument("--k", type=_k_values, default=None, metavar="K,K", help="wrist recall@k for each k (default: 1,5)")
    add_json_flag(mp)
    mp.set_defaults(func=run_models)

    from cadgrasp.cli.bench_main import add_main_parsers

    add_main_parsers(s)


def _device_line(d: dict, *keys: str) -> str:
    extra = "".join(f", {k} {d[k]}" for k in keys)
    gpu = f", {d['gpu']}" if "gpu" in d else ""
    return f"device: {d['cpu']} ({d['cpu_count']} cores){gpu}{extra}, torch device {d['device']}"


def run_eval(args: argparse.Namespace) -> int:
    from cadgrasp.bench.evaluator_bench import EvalBenchConfig, bench_evaluator
    from cadgrasp.sim_eval import EvalConfig

    cfg = config_from_args(EvalBenchConfig, args, evaluator=config_from_args(EvalConfig, args))
    r = bench_evaluator(cfg)
    if args.json:
        print_json(r)
        return 0
    c, d = r["config"], r["device"]
    print(
        f"evaluator benchmark: hand {c['hand']}, {c['num_objects']} objects, {c['trials']} trials, mode {c['mode']}, "
        f"{c['workers']} worker threads, dt {c['timestep_s'] * 1000:.2f} ms, {c['control_steps']} control steps"
    )
    print(_device_line(d, "mujoco", "torch"))
    print(
        f"  {r['s_per_trial'] * 1000:.1f} ms per trial -> {r['trials_per_hour']:.0f} trials/hour "
        f"(fully simulated {r['fully_simulated_fraction']:.0%}, success {r['success_rate']:.0%}); "
        f"{r['us_per_physics_step']:.1f} us per physics step"
    )
    if r.get("verdicts_judged"):
        print(
            f"  stored grasps of {r['verdicts']} judged again: {r['verdict_agreement']:.1%} of "
            f"{r['verdicts_judged']} still succeed ({r['verdicts_wall_s']:.0f} s)"
        )
    bars = ", ".join(
        f"{k} {'met' if v['met'] else 'not met'} (bar {v['bar']:g})"
        for k, v in r["bars"].items()
        if v["met"] is not None
    )
    print(f"  bars: {bars}")
    return 0


def run_scenes(args: argparse.Namespace) -> int:
    from cadgrasp.bench.scenes_bench import ScenesBenchConfig, bench_scenes
    from cadgrasp.data.generate import GenerateConfig
    from cadgrasp.data.render import RenderConfig
    from cadgrasp.rendering import CloudConfig

    d = ScenesBenchConfig()
    cfg = config_from_args(
        ScenesBenchConfig,
        args,
        generate=config_from_args(GenerateConfig, args, base=d.generate),
        render=config_from_args(RenderConfig, args, base=d.render),
        cloud=config_from_args(CloudConfig, args, base=d.cloud),
    )
    r = bench_scenes(cfg)
    if args.json:
        print_json(r)
        return 0
    c, d = r["config"], r["device"]
    print(
        f"scenes benchmark: {c['scenes']} {c['density']} scenes of {c['objects']} (seed {c['seed']}); "
        f"{c['views']} views {c['size'][0]}x{c['size'][1]} of {c['rendered_scenes']} of them, backend "
        f"{c['backend']}, {c['n_points']} points per cloud"
    )
    print(_device_line(d, "mujoco"))
    print(f"  generation + settling: {r['scenes_per_minute']:.1f} scenes/min ({r['mean_objects']:.1f} objects each)")
    print(
        f"  render + point cloud:  {r['views_per_second']:.1f} views/s "
        f"(render {r['render_ms']:.1f} ms, cloud {r['cloud_ms']:.1f} ms)"
    )
    return 0


def run_ibs(args: argparse.Namespace) -> int:
    from cadgrasp.bench.ibs_bench import IBSBenchConfig, bench_ibs
    from cadgrasp.ibs.grid import IBSGrid
    from cadgrasp.ibs.labels import IBSLabelConfig

    labels = config_from_args(IBSLabelConfig, args, grid=config_from_args(IBSGrid, args))
    r = bench_ibs(config_from_args(IBSBenchConfig, args, labels=labels))
    if args.json:
        print_json(r)
        return 0
    c, d = r["config"], r["device"]
    print(
        f"IBS benchmark: {c['grasps']} LEAP grasps in a {c['scene_objects']}-object {c['density']} {c['objects']} "
        f"scene, {c['resolution']}^3 grid ({c['voxel_mm']:.1f} mm), nearest neighbours {c['nn_backend']}"
    )
    print(_device_line(d, "torch"))
    print(
        f"  {r['labels_per_second']:.2f} labels/s ({r['ms_per_label']:.0f} ms each; setup {r['setup_s']:.1f} s "
        f"per scene); mean surface voxels {r['mean_occupied_voxels']:.0f}"
    )
    return 0


def run_oracle(args: argparse.Namespace) -> int:
    from cadgrasp.bench.inputs import dataset_layout
    from cadgrasp.bench.oracle import OracleBenchConfig, bench_oracle
    from cadgrasp.pipeline import PipelineConfig

    pipeline = config_from_args(PipelineConfig, args, optimizer=optimizer_from_args(args))
    cfg = config_from_args(OracleBenchConfig, args, pipeline=pipeline)
    layout = dataset_layout(args.dir, grasps=True)
    executor = executor_from_args(args)
    if args.ray is not None:
        with executor:  # one Ray connection for every simulation run
            r = bench_oracle(layout, cfg, executor)
    else:
        r = bench_oracle(layout, cfg)
    if args.json:
        print_json(r)
        return 0
    c, d = r["config"], r["device"]
    invalid = "included" if c["include_invalid_ibs"] else f"{c['invalid_ibs']} skipped"
    print(
        f"oracle benchmark: hand {c['hand']} on {c['ibs_hand']} IBS, {c['grasps']} grasps from {c['dataset']}, "
        f"k = {c['particles']}, {c['iterations']} iterations, {c['ibs']}; IBS failing the force-closure "
        f"filter: {invalid}"
    )
    print(_device_line(d, "torch"))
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
            if "success_strict_before" in v:
                gp, sp = v["grasp_penetration_mm"], v["self_penetration_mm"]
                print(
                    f"    {'':17s} strict by the rule before the grasp-pose checks {v['success_strict_before']:.0%}; "
                    f"on the cover: penetration median {gp['median']:.1f} / p90 {gp['p90']:.1f} mm, "
                    f"self-penetration median {sp['median']:.1f} / p90 {sp['p90']:.1f} mm"
                )
            if "success_strict_gentle" in v:
                print(
                    f"    {'':17s} robustness, strict: under a gentle squeeze {v['success_strict_gentle']:.0%}, "
                    f"wrist jittered 2 mm / 2 deg {v['success_strict_jitter']:.0%} of the copies"
                )
            if "critic" in v:
                cr, wo = v["critic"], v["critic"]["without_critic"]
                auc = "n/a" if cr["auc_strict"] is None else f"{cr['auc_strict']:.2f}"
                print(
                    f"    {'':17s} the same particles without the critic (energy's choice): protocol "
                    f"{wo['success_protocol']:.1%}, strict {wo['success_strict']:.1%}; the critic changed "
                    f"{cr['changed_choices']} choices, AUC {auc}, ECE {cr['ece']:.3f}, "
                    f"{1000 * cr['seconds_per_grasp']:.1f} ms/grasp"
                )
                judged = ", ".join(
                    f"{k} {v['value']:.3g} (bar {v['bar']:g}: {'met' if v['met'] else 'NOT met'})"
                    for k, v in cr["bars"].items()
                    if k != "met"
                )
                print(f"    {'':17s} the critic's bars: {judged}")
        sd = block["seeds"]
        if len(sd["per_seed"]) > 1:
            each = ", ".join(
                f"{x['seed']}: {x['success_protocol']:.1%} / {x['success_strict']:.1%}" for x in sd["per_seed"]
            )
            print(f"    full, per stage-2 seed (protocol / strict): {each}")
        bars = block["bars"]
        judged = ", ".join(
            f"{k.removeprefix('success_')} {v['value']:.1%} (bar {v['bar']:.0%}: {'met' if v['met'] else 'not met'})"
            for k, v in bars.items()
            if k.startswith("success_")
        )
        print(f"    the data bars on the mean of {len(sd['per_seed'])} seed(s): {judged}")
        if "attempts" in block:
            a = block["attempts"]
            for mode in ("protocol", "strict"):
                m = a[mode]
                print(
                    f"    {a['attempts']} single-particle attempts per IBS, {mode}: one attempt "
                    f"{m['success_one_attempt']:.0%}, lowest energy {m['success_lowest_energy']:.0%}, best of "
                    f"{a['attempts']} {m['success_best_of_n']:.0%} (all fail {m['fraction_all_attempts_fail']:.0%})"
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


def run_critic(args: argparse.Namespace) -> int:
    from cadgrasp.bench.critic_bench import CriticBenchConfig, bench_critic

    r = bench_critic(args.dir, config_from_args(CriticBenchConfig, args), args.device)
    if args.json:
        print_json(r)
        return 0
    c = r["config"]
    print(
        f"critic benchmark: {c['model']} on {c['attempts']} attempts of the {c['scenes']} hold-out scenes of "
        f"{c['dataset']}/{c['split']}; device {c['device']} ({c['torch_threads']} torch threads)"
    )
    e2e = ", ".join(
        f"{k.removeprefix('batch_')} at once {v:.2f} ms" for k, v in r["ms_per_candidate_end_to_end"].items()
    )
    b = r["bars"]["ms_per_candidate"]
    met = "met" if b["met"] else "NOT met"
    print(f"  time per candidate, one thread, crop + features + network: {e2e} (bar {b['bar']:.0f} ms: {met})")
    for src, v in r["sources"].items():
        auc = "n/a" if v["auc_strict"] is None else f"{v['auc_strict']:.3f}"
        auc_e = "n/a" if v["auc_energy"] is None else f"{v['auc_energy']:.3f}"
        sel = v["selection"]
        print(
            f"  {src}: {v['attempts']} attempts, strict base rate {v['base_rate_strict']:.1%}; AUC {auc} (energy "
            f"alone {auc_e}), Brier {v['brier']:.3f}, ECE {v['ece']:.3f}"
        )
        print(
            f"    choosing among the particles of {sel['ibs']} IBS (strict / protocol): lowest energy "
            f"{sel['energy']['strict']:.1%} / {sel['energy']['protocol']:.1%}, critic {sel['critic']['strict']:.1%} "
            f"/ {sel['critic']['protocol']:.1%}, random {sel['random']['strict']:.1%}, best of k "
            f"{sel['best_of_k']['strict']:.1%}"
        )
    return 0


def run_synth(args: argparse.Namespace) -> int:
    from cadgrasp.bench.inputs import dataset_layout
    from cadgrasp.bench.synth_bench import SynthBenchConfig, bench_synth
    from cadgrasp.data.generate import GenerateConfig
    from cadgrasp.data.synth import SynthRequest
    from cadgrasp.synthesis.synthesizer import SynthConfig

    request = config_from_args(SynthRequest, args, synth=config_from_args(SynthConfig, args))
    generate = config_from_args(GenerateConfig, args, base=SynthBenchConfig().generate)
    cfg = config_from_args(SynthBenchConfig, args, request=request, generate=generate)
    folder = None if args.dir is None else dataset_layout(args.dir).root  # checked before any work
    r = bench_synth(cfg, folder)
    if args.json:
        print_json(r)
        return 0
    c, d = r["config"], r["device"]
    source = f"the scenes of {c['dataset']}" if c["dataset"] else f"{c['density']} scenes of {c['objects']}"
    print(
        f"synthesis benchmark: hand {c['hand']}, {c['scenes']} {source}, "
        f"{c['batch']} candidates x {c['max_rounds']} round(s) per object, {c['iterations']} iterations, "
        f"keep <= {c['grasps_per_object']} per object, {c['workers']} worker processes"
    )
    print(_device_line(d, "torch", "mujoco"))
    rej = ", ".join(f"{k} {v}" for k, v in r["rejected"].items() if v)
    print(
        f"  {r['validated']} validated of {r['candidates']} candidates ({r['success_fraction']:.0%} of those tested; "
        f"rejected: {rej}; {r['skipped']} not tested, their object had enough); "
        f"{r['strict_success']} also pass strict mode; {r['objects_with_a_grasp']}/{r['objects_total']} objects"
    )
    print(
        f"  {r['wall_s']:.0f} s wall -> {r['validated_per_hour']:.0f} validated, "
        f"{r['kept_per_hour']:.0f} kept grasps/hour "
        f"({r['candidates_per_hour']:.0f} candidates/hour); summed: optimize {r['optimize_s_total']:.0f} s, "
        f"simulate {r['simulate_s_total']:.0f} s"
    )
    print(f"  re-evaluation agreement: {r['reevaluation_agreement']:.1%} of {r['reevaluated']} kept grasps")
    return 0


def _k_values(text: str) -> tuple[int, ...]:
    """``--k 1,5``: comma-separated integers >= 1."""
    try:
        ks = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        ks = ()
    if not ks or min(ks) < 1:
        raise argparse.ArgumentTypeError(f"expected integers >= 1 separated by commas like 1,5, got {text!r}")
    return ks


def run_models(args: argparse.Namespace) -> int:
    from cadgrasp.bench.models_bench import ModelsBenchConfig, bench_models

    extra = {"k": args.k} if args.k is not None else {}
    r = bench_models(args.dir, config_from_args(ModelsBenchConfig, args, **extra))
    if args.json:
        print_json(r)
        return 0
    c, d, t = r["config"], r["device"], r["timing"]
    where = " (in-sample: the IBS baselines' training data is DATA itself)" if c["in_sample"] else ""
    print(
        f"models benchmark: {r['n_views']} views of {c['data']}{where}, {c['n_points']} points each, no augmentation, "
        f"seed {c['seed']}; wrist: {c['n_seeds']} seeds per view, sampler {t['wrist_sampler']} "
        f"({t['wrist_steps']} steps), recall within 2 cm / 15 deg; IBS: {c['ibs_per_view']} per view, sampler "
        f"{t['ibs_sampler']} ({t['ibs_steps']} steps), baselines from {c['train']} ({c['train_ibs']} training IBS)"
    )
    for kind, m in c["models"].items():
        sha = r["weights"][kind]
        print(f"  {kind}: {m['source']} ({m['label']}" + (f", sha256 {sha[:12]}" if sha else "") + ")")
    if c["wrist_scene_net"]:
        print(f"  wrist features from the scene network: {c['wrist_scene_net']}")
    print(_device_line(d, "torch", "torch_threads"))

    def num(v: float | None) -> str:
        return "-" if v is None else f"{v:.3f}"

    print(f"  {'metric (higher is better)':28s} {'model':>7s} {'baseline':>9s}  baseline name (n)")
    notes = {}
    for name, m in r["metrics"].items():
        if m.get("note"):
            notes.setdefault(m["note"], []).append(name)
        print(f"  {name:28s} {num(m['model']):>7s} {num(m['baseline']):>9s}  {m['baseline_name']} ({m['n']})")

    def sec(v: float | None) -> str:
        return "-" if v is None else f"{v:.3f} s"

    print(
        f"  time: scene network {sec(t['scene_net_s_per_view'])}/view, seed selection "
        f"{sec(t.get('seed_selection_s_per_view'))}/view, wrist {sec(t['wrist_s_per_view'])}/view, "
        f"IBS {sec(t['ibs_s_per_item'])}/item"
    )
    met = {True: "met", False: "NOT met", None: "not measured"}
    print(
        "  speed targets (2 CPU cores): "
        + ", ".join(f"{k} <= {v['target_s']} s {met[v['met']]}" for k, v in t["targets"].items())
    )
    for note, names in notes.items():
        print(f"  note ({', '.join(names)}): {note}")
    return 0
