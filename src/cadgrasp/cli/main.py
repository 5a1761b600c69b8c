"""cadgrasp: dexterous grasping in clutter (CADGrasp) on MuJoCo and PyTorch.

Subcommands: demo, predict, scenes, synth, data, ibs, train, eval, hands, assets, bench. ``cadgrasp <cmd> --help``
for each.
Exit codes: 0 done, 1 a check found problems, 2 bad input (one line on stderr naming the flag or file and
the fix), 130 interrupted (Ctrl-C), 143 terminated (SIGTERM; a job's worker processes are stopped with it).
"""

import argparse
import importlib
import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import NoReturn

from cadgrasp.cli._common import CliParser, input_error_message

COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("cadgrasp.cli.demo", "bundled held-out scene: predict with the learned pipeline, simulate, pictures"),
    "predict": ("cadgrasp.cli.predict", "grasps for one depth image or point cloud of a table (learned pipeline)"),
    "scenes": ("cadgrasp.cli.scenes", "generate, render and show cluttered scenes"),
    "synth": ("cadgrasp.cli.synth", "grasp-data synthesis: validated grasps and graspness labels"),
    "data": ("cadgrasp.cli.data", "dataset folders: `data info DIR` reports what one holds"),
    "ibs": ("cadgrasp.cli.ibs", "sparse IBS labels of a dataset (resumable); `ibs show DIR` draws one"),
    "train": (
        "cadgrasp.cli.train",
        "train a stage-1 model (scene, wrist, scene_wrist, ibs) on a dataset folder; resumable",
    ),
    "eval": ("cadgrasp.cli.evaluate", "evaluate grasps in a scene (lift protocol, MuJoCo)"),
    "hands": ("cadgrasp.cli.hands", "list or check the registered hands"),
    "assets": ("cadgrasp.cli.assets", "fetch or list pinned third-party assets"),
    "bench": ("cadgrasp.cli.bench", "benchmarks (print configuration and device)"),
}
"""Subcommand -> (module with ``add_parser(sub)``, one-line help for ``cadgrasp --help``). The help is
repeated here so that ``cadgrasp --help`` imports no subcommand (tests check it matches the module's)."""


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser of every command (``argv`` None), or of the command named in ``argv`` only.

    Building one command's flags imports its module and the config dataclasses it reads (torch, mujoco);
    the other commands get a stub that only lists them, so ``cadgrasp --help`` and ``cadgrasp CMD ...``
    pay for one command's imports at most."""
    from cadgrasp.version import __version__

    chosen = None if argv is None else next((a for a in argv if not a.startswith("-")), "")
    # Subparsers are built with the parent's class, so every level reports usage errors in one line.
    p = CliParser(
        prog="cadgrasp",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"cadgrasp {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_line) in COMMANDS.items():
        if chosen is None or name == chosen:
            importlib.import_module(module).add_parser(sub)
        else:
            sub.add_parser(name, help=help_line)
    return p


class _QuietParser(argparse.ArgumentParser):
    """Reads the earlier forms' flags only; a malformed one is left to today's parser to report."""

    def error(self, message: str) -> NoReturn:
        raise ValueError(message)


def current_grammar(argv: list[str]) -> tuple[list[str], str | None]:
    """``argv`` in today's grammar, ``cadgrasp <noun> <verb> [DIR]`` with positional inputs, and the deprecation
    line for an earlier form (None: already today's). The earlier forms, kept for one release:
    ``ibs DIR [flags]`` (now ``ibs label DIR``), ``ibs DIR [flags] show [flags]`` (now ``ibs show DIR``; of the
    flags before ``show`` only ``--json`` ever applied to it) and ``eval --scene S --grasps G`` (now ``eval S G``)."""
    if len(argv) >= 2 and argv[0] == "ibs" and not argv[1].startswith("-") and argv[1] not in ("label", "show"):
        if "show" in argv[2:]:
            k = argv.index("show", 2)
            before = ["--json"] if "--json" in argv[2:k] else []
            new = ["ibs", "show", argv[1], *argv[k + 1 :], *before]
            return new, f"`cadgrasp ibs DIR show` is deprecated; use `cadgrasp ibs show {argv[1]}`"
        return ["ibs", "label", *argv[1:]], f"`cadgrasp ibs DIR` is deprecated; use `cadgrasp ibs label {argv[1]}`"
    if argv[:1] == ["eval"]:
        old = _QuietParser(add_help=False, allow_abbrev=False)
        old.add_argument("--scene")
        old.add_argument("--grasps")
        try:
            found, rest = old.parse_known_args(argv[1:])
        except ValueError:  # e.g. --scene without a file: today's parser says so
            return argv, None
        if found.scene is not None or found.grasps is not None:
            files = [f for f in (found.scene, found.grasps) if f is not None]
            deprecated = "`cadgrasp eval --scene S --grasps G` is deprecated; use `cadgrasp eval SCENE GRASPS`"
            return ["eval", *files, *rest], deprecated
    return argv, None


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the exit code (usage errors included: argparse's exit is caught)."""
    argv, deprecated = current_grammar(list(sys.argv[1:] if argv is None else argv))
    if deprecated is not None:
        print(f"cadgrasp: {deprecated} (the old form goes in the next release)", file=sys.stderr)
    try:
        args = build_parser(argv).parse_args(argv)
    except SystemExit as exc:  # --help, --version (0) and one-line usage errors (2)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    prog = getattr(args, "_prog", "cadgrasp")
    restore = terminate_as_interrupt()
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print(f"{prog}: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except BrokenPipeError:  # `cadgrasp ... | head`: the reader left; exit quietly, as Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except Exception as exc:
        msg = input_error_message(exc)
        if msg is None:  # a bug, not bad input: keep the traceback
            raise
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 2
    finally:
        restore()


class Terminated(BaseException):
    """SIGTERM arrived (``kill``, a scheduler's stop): raised in the main thread, so every ``with`` and ``finally``
    on the way out runs, as for Ctrl-C: a job's pool of worker processes is terminated and files already written
    stay (a rerun resumes). A BaseException, like KeyboardInterrupt, so ``except Exception`` does not swallow it."""


def terminate_as_interrupt() -> Callable[[], None]:
    """Make SIGTERM raise :class:`Terminated` in the main thread; returns the function that puts the old handler
    back (a no-op outside the main thread, where Python cannot install handlers)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(signum: int, frame: object) -> None:
        raise Terminated()

    old = signal.signal(signal.SIGTERM, handler)
    return lambda: signal.signal(signal.SIGTERM, old if old is not None else signal.SIG_DFL)


def entrypoint() -> None:
    sys.exit(main())


if __name__ == "__main__":
    entrypoint()
