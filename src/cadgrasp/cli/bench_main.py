"""``cadgrasp bench main|ablation|runtime``: the paper's tables on our test scenes (``cadgrasp.bench.main.bench``,
``docs/benchmark.md``). Each prints its configuration, device, model checksums and data version first."""

import argparse
from pathlib import Path

from cadgrasp.cli._common import add_json_flag, executor_from_args, int_at_least, print_json, progress_bar
from cadgrasp.cli._config_args import add_config_arguments, config_from_args
from cadgrasp.cli._stage2_args import add_stage2_arguments, optimizer_from_args
from cadgrasp.errors import CadGraspError

DEFAULT_DATA = Path("data/test")

STAGE1_FLAGS = [
    "n_seeds",
    "wrist_top_k",
    "wrist_steps",
    "ibs_sampler",
    "ibs_template_start_t",
    "ibs_steps",
    "ibs_occupancy_budget",
    "ibs_workers",
]
BENCH_EXCLUDE = ["stage1", "pipeline", "device"]

RAY_HELP = (
    "make each scene (all its seeds, views and rows, simulated) as a Ray task with one CPU; the worker loads the "
    "models from the same weight folders and the driver writes the run folder and shows progress. --ray alone: "
    "this machine's Ray (or a private one), --ray ADDRESS: that cluster, whose nodes see DIR and the weights at "
    'the same paths (the optional extra: pip install -e ".[ray]"; docs/cluster.md); the same results, timings '
    "aside; give it after DIR (default: off)"
)
RUNTIME_RAY_WHY = (
    "bench runtime runs without --ray: it measures seconds per stage, and concurrent one-thread Ray tasks on "
    "shared cores would time their contention, not the pipeline"
)


def add_main_parsers(s: argparse._SubParsersAction) -> None:
    from cadgrasp.bench.main.bench import MainBenchConfig
    from cadgrasp.pipeline import PipelineConfig
    from cadgrasp.stage1.learned import LearnedStage1Config

    helps = {
        "main": "Table 1: success rate per density (protocol and strict) of cadgrasp, one_stage and oracle",
        "ablation": "Table 3: cadgrasp without IBS ranking / grasp ranking (k = 1) / decomposition (default: dense)",
        "runtime": "runtime table: seconds per stage per returned grasp (cadgrasp, one_stage), no simulation",
    }
    for name, fn in (("main", run_main), ("ablation", run_ablation), ("runtime", run_runtime)):
        p = s.add_parser(name, help=helps[name], description=helps[name] + "; see docs/benchmark.md")
        p.add_argument(
            "dir",
            nargs="?",
            type=Path,
            default=DEFAULT_DATA,
            metavar="DIR",
            help=f"dataset folder: test scene files <scene>.json, grasps/ for the oracle row (default: {DEFAULT_DATA})",
        )
        defaults = MainBenchConfig(densities=("dense",)) if name == "ablation" else None
        add_config_arguments(
            p,
            MainBenchConfig,
            exclude=BENCH_EXCLUDE
            + (["rows"] if name == "ablation" else [])
            + (["runtime_threads"] if name != "runtime" else []),
            types_={"views_per_scene": int_at_least(1), "seeds": int_at_least(1)},
            defaults=defaults,
        )
        add_config_arguments(p, LearnedStage1Config, include=STAGE1_FLAGS)
        add_stage2_arguments(p)
        add_config_arguments(p, PipelineConfig, include=["device", "ibs_rounds", "critic", "critic_particles"])
        p.add_argument(
            "--out",
            type=Path,
            default=None,
            metavar="RUN",
            help="run folder for the JSON, Markdown tables and PNGs (default: none)",
        )
        p.add_argument(
            "--ray",
            nargs="?",
            const="local",
            default=None,
            metavar="ADDRESS",
            help=RAY_HELP if name != "runtime" else f"refused: {RUNTIME_RAY_WHY} (default: off)",
        )
        add_json_flag(p)
        p.set_defaults(func=fn, _bench_name=name)


def _config(args: argparse.Namespace):
    from cadgrasp.bench.main.bench import MainBenchConfig
    from cadgrasp.pipeline import PipelineConfig
    from cadgrasp.stage1.learned import LearnedStage1Config

    pipeline = config_from_args(PipelineConfig, args, optimizer=optimizer_from_args(args))
    extra = {"device": pipeline.device}
    base = MainBenchConfig(densities=("dense",)) if args._bench_name == "ablation" else None
    return config_from_args(
        MainBenchConfig, args, base=base, stage1=config_from_args(LearnedStage1Config, args), pipeline=pipeline, **extra
    )


def _print_header(r: dict) -> None:
    c, d, data, code = r["config"], r["device"], r["data"], r["code"]
    e = r["effective"]
    print(
        f"bench {r['benchmark']}: {c['dataset']}, hand {c['hand']}, densities {','.join(c['densities'])}, "
        f"{c['scenes_per_density'] or 'all'} scenes per density x {e['views_per_scene']} views, seeds {e['seeds']}, "
        f"rows {','.join(e['rows'])}; {c['stage1']['n_seeds']} wrist seeds, top-{c['stage1']['wrist_top_k']}, "
        f"k = {c['pipeline']['optimizer']['particles']}, {c['pipeline']['optimizer']['iterations']} iterations"
    )
    gpu = f", {d['gpu']}" if "gpu" in d else ""
    threads = e.get("torch_threads", d["torch_threads"])  # what the scenes were made with
    print(f"device: {d['cpu']} ({d['cpu_count']} cores){gpu}, torch {threads} threads, torch device {d['device']}")
    for name, m in r["models"].items():
        print(f"  {name}: {m['path']} sha256 {m['sha256'][:12]} ({m.get('steps')} steps, preset {m.get('preset')})")
    if r.get("weights_note"):
        print(f"  note: {r['weights_note']}")
    dirty = " + uncommitted changes" if code.get("dirty") else ""
    print(
        f"code: git {(code.get('revision') or 'unknown')[:12]}{dirty}; data: scenes+grasps sha256 "
        f"{data['scenes_and_grasps_sha256'][:12]}, {len(data['manifests_sha256'])} manifests"
    )


def _print_results(r: dict) -> None:
    from cadgrasp.bench.main.report import success_cell

    dens = r["config"]["densities"]
    for mode in ("protocol", "strict"):
        print(f"  success rate [%] {mode}: " + " | ".join(dens))
        for row in r["effective"]["rows"]:
            print(f"    {row:20s} " + " | ".join(success_cell(r["results"][d][mode].get(row)) for d in dens))
    judge = r.get("judge", {})
    if judge:
        print(
            "  the judge, all densities: strict by the rule before | penetration / self-penetration median, p90 "
            "[mm] | strict under a gentle squeeze | jittered copies held"
        )
        for row, j in judge.items():
            if not j.get("n"):
                continue
            gp, sp = j["grasp_penetration_mm"], j["self_penetration_mm"]
            robust = " | ".join(
                f"{j[k]:.0%}" if k in j else "-" for k in ("success_strict_gentle", "success_strict_jitter")
            )
            print(
                f"    {row:20s} {j['success_strict_before']:.0%} | {gp['median']:.1f}, {gp['p90']:.1f} / "
                f"{sp['median']:.1f}, {sp['p90']:.1f} | {robust}"
            )
    print(f"  {r['paper']['benchmark']}")


def _finish(r: dict, args: argparse.Namespace, extra) -> int:
    if args.json:
        print_json({k: v for k, v in r.items() if k != "grasps"} if args.out else r)
        return 0
    _print_header(r)
    extra(r)
    print(f"  wall {r['wall_s']:.0f} s" + (f"; written to {args.out}" if args.out else ""))
    return 0


def _run_bench(fn, args: argparse.Namespace) -> dict:
    """``fn(layout, config, out, executor=..., progress=...)`` with ``--ray``'s executor (connected once, after
    the checks that need no Ray: a missing extra or a GPU device fails before any work) and a progress bar."""
    import contextlib

    from cadgrasp.bench.inputs import dataset_layout

    cfg = _config(args)
    layout = dataset_layout(args.dir)
    executor = executor_from_args(args) if getattr(args, "ray", None) is not None else None
    kw = {}
    if executor is not None:
        from cadgrasp.data.executor import require_cpu_device

        require_cpu_device(executor, cfg.device)
        kw["executor"] = executor
    with executor or contextlib.nullcontext():  # one Ray connection for the whole run
        with progress_bar(0, f"bench {args._bench_name}", enabled=not args.json, unit="scene") as bar:
            return fn(layout, cfg, args.out, progress=bar, **kw)


def run_main(args: argparse.Namespace) -> int:
    from cadgrasp.bench.main.bench import bench_main

    r = _run_bench(bench_main, args)

    def extra(r: dict) -> None:
        _print_results(r)
        paper = r["paper"]["main"].get(r["config"]["hand"], {})
        for row, v in paper.items():
            print(f"    paper {row:14s} " + " | ".join(f"{100 * v[d]:.1f}" for d in r["config"]["densities"]))
        goal = r["goals"]["ahead_of_one_stage"]["met"]
        if goal is not None:
            verdict = "met" if goal else "NOT met"
            print(f"  goal: cadgrasp ahead of one_stage on every density in both modes: {verdict}")
        for row, v in r["penetration"].items():
            if v["n"]:
                print(f"  penetration {row}: mean {v['mean_mm']:.2f} / max {v['max_mm']:.2f} mm")
        for row, v in r["thumb_diversity"].items():
            if v.get("n"):
                print(
                    f"  thumb diversity {row}: mean std {v['mean_std_rad']:.3f} rad, "
                    f"entropy {v['mean_entropy_bits']:.2f} bits"
                )

    return _finish(r, args, extra)


def run_ablation(args: argparse.Namespace) -> int:
    from cadgrasp.bench.main.bench import bench_ablation

    r = _run_bench(bench_ablation, args)
    return _finish(r, args, _print_results)


def run_runtime(args: argparse.Namespace) -> int:
    from cadgrasp.bench.main.bench import bench_runtime

    if args.ray is not None:
        raise CadGraspError(RUNTIME_RAY_WHY)
    r = _run_bench(bench_runtime, args)

    def extra(r: dict) -> None:
        p = r["paper"]["runtime_s_per_grasp"]
        stages = ["wrist_pose_estimation", "ibs_generation", "ibs_ranking", "optimization", "total"]
        print("  seconds per grasp: " + " | ".join(stages))
        for row, v in r["runtime"].items():
            g = v["s_per_grasp"]
            print(f"    {row:12s} " + " | ".join(f"{g[s]:.2f}" if s in g else "-" for s in stages))
        print("    paper        " + " | ".join(f"{p[s]:.2f}" for s in stages) + f" ({p['device']})")
        for row, v in r["runtime"].items():
            if v.get("goal_met") is not None:
                verdict = "met" if v["goal_met"] else "NOT met"
                print(f"  {row}: goal <= {v['goal_s_per_grasp']} s per grasp {verdict}")

    return _finish(r, args, extra)
