"""cadgrasp: dexterous grasping in clutter (CADGrasp) on MuJoCo and PyTorch.

Subcommands: demo, scenes, synth, ibs, eval, hands, assets, bench. ``cadgrasp <cmd> --help`` for each.
"""

import argparse
import sys

from cadgrasp.errors import CadGraspError


def build_parser() -> argparse.ArgumentParser:
    from cadgrasp.cli import assets, bench, demo, evaluate, hands, ibs, scenes, synth

    p = argparse.ArgumentParser(prog="cadgrasp", description=__doc__.splitlines()[0])
    from cadgrasp.version import __version__

    p.add_argument("--version", action="version", version=f"cadgrasp {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for mod in (demo, scenes, synth, ibs, evaluate, hands, assets, bench):
        mod.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    from cadgrasp.cli.ibs import normalize_argv

    argv = normalize_argv(list(sys.argv[1:] if argv is None else argv))
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CadGraspError as exc:
        print(f"cadgrasp: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cadgrasp: interrupted", file=sys.stderr)
        return 130


def entrypoint() -> None:
    sys.exit(main())


if __name__ == "__main__":
    entrypoint()
