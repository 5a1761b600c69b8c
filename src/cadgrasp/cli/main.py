"""cadgrasp: dexterous grasping in clutter (CADGrasp) on MuJoCo and PyTorch.

Subcommands: demo, scenes, synth, ibs, eval, hands, assets, bench. ``cadgrasp <cmd> --help`` for each.
Exit codes: 0 done, 1 a check found problems, 2 bad input (one line on stderr naming the flag or file and
the fix), 130 interrupted.
"""

import argparse
import sys

from cadgrasp.cli._common import CliParser, input_error_message


def build_parser() -> argparse.ArgumentParser:
    from cadgrasp.cli import assets, bench, demo, evaluate, hands, ibs, scenes, synth
    from cadgrasp.version import __version__

    # Subparsers are built with the parent's class, so every level reports usage errors in one line.
    p = CliParser(
        prog="cadgrasp",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"cadgrasp {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for mod in (demo, scenes, synth, ibs, evaluate, hands, assets, bench):
        mod.add_parser(sub)
    return p


def _legacy_argv(argv: list[str]) -> list[str]:
    # NOTE: transitional. cli/ibs.py still spells `cadgrasp ibs DIR` by rewriting argv; once it takes the
    # dataset as its positional argument (with `show` as an optional subcommand after it) it drops
    # `normalize_argv` and this becomes a no-op.
    from cadgrasp.cli import ibs

    normalize = getattr(ibs, "normalize_argv", None)
    return normalize(argv) if normalize is not None else argv


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the exit code (usage errors included: argparse's exit is caught)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(_legacy_argv(argv))
    except SystemExit as exc:  # --help, --version (0) and one-line usage errors (2)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    prog = getattr(args, "_prog", "cadgrasp")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        msg = input_error_message(exc)
        if msg is None:  # a bug, not bad input: keep the traceback
            raise
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 2


def entrypoint() -> None:
    sys.exit(main())


if __name__ == "__main__":
    entrypoint()
