"""``cadgrasp train TASK DATA --preset NAME --out RUN``: train a stage-1 model on a dataset folder.

TASK is ``scene`` (scene network: objectness, graspness, features), ``wrist`` (wrist-pose diffusion) or
``ibs`` (IBS occupancy diffusion); DATA a dataset folder with the labels the task reads (``docs/data.md``).
Presets: ``ci`` (seconds), ``cpu`` (the shipped default weights), ``gpu``. RUN gets ``metrics.jsonl``,
``loss.png``, ``checkpoint/`` and the final ``model.safetensors`` + ``config.json``. Ctrl-C writes a
checkpoint and stops; the same command with ``--resume`` continues it and ends with the same weights as an
uninterrupted run. A RUN folder made with other settings is refused unless ``--overwrite``.

Data-parallel: ``torchrun --nproc_per_node N -m cadgrasp train ...`` (or ``--nproc N``, which starts that
torchrun on this machine) trains one run on N processes: the preset's batch is the global batch, shared by
the ranks; rank 0 writes RUN and prints; ``--resume`` works with any number of processes
(``docs/cluster.md``).
"""

import argparse
import subprocess
import sys

from cadgrasp.cli._common import add_json_flag, dataset_folder, device_name, int_at_least, print_json, progress_bar

HELP = "train a stage-1 model (scene, wrist, scene_wrist, ibs) on a dataset folder; resumable"


def task_name(s: str) -> str:
    """argparse type of TASK: a registered training task (checked without importing it)."""
    from cadgrasp.training import TASKS

    if s not in TASKS:
        raise argparse.ArgumentTypeError(f"unknown training task {s!r}; tasks: {', '.join(TASKS)}")
    return s


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help=HELP, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "task",
        metavar="TASK",
        type=task_name,
        help="scene, wrist, scene_wrist (the two jointly, as the official) or ibs",
    )
    p.add_argument("data", metavar="DATA", help="the dataset folder to train on (e.g. data/train)")
    p.add_argument("--preset", required=True, help="named training preset of the task: ci, cpu or gpu (required)")
    p.add_argument("--out", required=True, metavar="RUN", help="run folder for the model, logs and checkpoints")
    p.add_argument("--steps", type=int_at_least(1), default=None, help="optimizer steps (default: the preset's)")
    p.add_argument("--device", type=device_name, default="cpu", help="cpu or cuda[:N] (default: cpu)")
    p.add_argument("--resume", action="store_true", help="continue the run in RUN from its checkpoint")
    p.add_argument(
        "--init",
        metavar="MODEL",
        default=None,
        help="start from the weights of a model folder (or a shipped kind, e.g. ibs_diffusion): fine-tune as data "
        "grows (default: random initialisation)",
    )
    p.add_argument("--overwrite", action="store_true", help="discard a run RUN holds and start over (default: refuse)")
    p.add_argument(
        "--nproc",
        type=int_at_least(1),
        default=1,
        metavar="N",
        help="data-parallel processes on this machine: runs `torchrun --standalone --nproc_per_node N` (default 1)",
    )
    add_json_flag(p)
    p.set_defaults(func=run_train)


def run_train(args: argparse.Namespace) -> int:
    from cadgrasp.training import TrainingInterrupted, get_task, train
    from cadgrasp.training.distributed import detect_world

    folder = dataset_folder(args.data)
    task = get_task(args.task)
    if args.preset not in task.presets:
        from cadgrasp.errors import UnknownNameError

        raise UnknownNameError(f"--preset of task {args.task}", args.preset, list(task.presets))
    world = detect_world()
    if args.nproc > 1:
        if world.distributed:
            from cadgrasp.errors import InputError

            raise InputError("--nproc inside torchrun: torchrun already started the processes; drop --nproc")
        from cadgrasp.training.distributed import World, check_batch_splits

        # Refused here in one line rather than by each of N ranks after they started.
        batch = task.presets[args.preset][2].batch_size
        check_batch_splits(batch, World(0, args.nproc), f"the global batch of preset {args.preset} ({batch})")
        return subprocess.call(torchrun_command(args))
    try:
        with progress_bar(0, f"train {args.task}", enabled=not args.json and world.main, unit="step") as bar:
            s = train(
                task,
                folder,
                args.preset,
                args.out,
                steps=args.steps,
                device=args.device,
                resume=args.resume,
                overwrite=args.overwrite,
                progress=bar,
                init=args.init,
            )
    except TrainingInterrupted as exc:
        if world.main:
            print(f"{args._prog}: {exc}", file=sys.stderr)
        return 130
    if not world.main:  # rank 0 reports for the run
        return 0
    if args.json:
        print_json(s)
        return 0
    rate = f", {s['samples_per_s']:.1f} samples/s" if s["samples_per_s"] else ""
    on = s["device"] if s["world_size"] == 1 else f"{s['world_size']} processes ({s['device']} on rank 0)"
    print(
        f"trained {s['task']} (preset {s['preset']}) for {s['steps']} steps on {on}: "
        f"{s['wall_s']:.1f} s{rate}; loss {_num(s['first_loss'])} -> {_num(s['final_loss'])}"
    )
    print(f"  model: {s['model']} (load with PretrainedModel.from_pretrained({s['out']!r}))")
    print(f"  metrics: {s['metrics']}; curve: {s['loss_png']}")
    return 0


def torchrun_command(args: argparse.Namespace) -> list[str]:
    """The ``torchrun --standalone`` command line that runs this ``cadgrasp train`` on ``--nproc`` processes."""
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={args.nproc}"]
    cmd += ["-m", "cadgrasp", "train", args.task, str(args.data), "--preset", args.preset, "--out", str(args.out)]
    if args.steps is not None:
        cmd += ["--steps", str(args.steps)]
    if args.init is not None:
        cmd += ["--init", str(args.init)]
    cmd += ["--device", args.device]
    cmd += [f for f, on in (("--resume", args.resume), ("--overwrite", args.overwrite), ("--json", args.json)) if on]
    return cmd


def _num(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.4g}"
