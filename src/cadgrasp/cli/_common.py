"""Helpers shared by subcommands: the parser class, flag validators, JSON output, one-line errors, progress bars.

One meaning per flag name: ``--hand`` is always a registered hand (:func:`hand_name`), ``--device`` always a
torch device that exists here (:func:`device_name`), ``--json`` always "print one JSON object instead of text".
"""

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

from cadgrasp.errors import CadGraspError

ProgressFn = Callable[[int, int, str], None]
"""What library jobs are handed to report progress: ``progress(n_done, n_total, note)``; ``n_done`` is the
absolute count of finished items (skipped ones included), ``note`` a short status ("" for none)."""


class CliParser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line: ``cadgrasp <cmd>: error: ... (see cadgrasp <cmd> --help)``.

    Subparsers inherit the class (argparse builds them with ``type(parent)``)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        ns, rest = super().parse_known_args(args, namespace)
        # The deepest subparser finishes first, so ``_prog`` names the full command ("cadgrasp hands check").
        if not hasattr(ns, "_prog"):
            ns._prog = self.prog
        return ns, rest

    def parse_args(self, args=None, namespace=None):  # type: ignore[override]
        ns, rest = self.parse_known_args(args, namespace)
        if rest:  # report it against the subcommand that was given, whose --help lists its flags
            sub = CliParser(prog=getattr(ns, "_prog", self.prog))
            sub.error(f"unrecognized arguments: {' '.join(rest)}")
        return ns


def one_line(message: object) -> str:
    """A message folded to a single line (whitespace runs, newlines included, become one space)."""
    return " ".join(str(message).split())


def input_error_message(exc: BaseException) -> str | None:
    """The one-line message for an exception caused by the user's input, or None for a bug (traceback)."""
    if isinstance(exc, CadGraspError):
        return one_line(exc)
    if isinstance(exc, (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError)):
        what = {
            FileNotFoundError: "no such file or folder",
            IsADirectoryError: "is a folder, a file is expected",
            NotADirectoryError: "a path component is not a folder",
            PermissionError: "permission denied",
        }[type(exc)]
        path = exc.filename if exc.filename is not None else one_line(exc)
        return f"cannot read {path}: {what}; check the path"
    return None


JSON_HELP = "print one machine-readable JSON object instead of text"


def add_json_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help=JSON_HELP)


def print_json(obj: object) -> None:
    json.dump(obj, sys.stdout, indent=2)
    sys.stdout.write("\n")


def hand_name(s: str) -> str:
    """argparse type of ``--hand``: any registered hand (built-in or added with ``register_hand``)."""
    from cadgrasp.kinematics import list_hands

    hands = list_hands()
    if s not in hands:
        raise argparse.ArgumentTypeError(
            f"unknown hand {s!r}; registered hands: {', '.join(hands)} "
            "(a new hand is added with cadgrasp.kinematics.register_hand)"
        )
    return s


def device_name(s: str) -> str:
    """argparse type of ``--device``: ``cpu`` or ``cuda[:N]`` with that CUDA device present."""
    try:
        return check_device(s)
    except CadGraspError as exc:
        # argparse prefixes "argument --device: "; keep the value ("cuda: no CUDA device ...").
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--device ")) from None


def check_device(device: str) -> str:
    """The torch device string, or a clear error when CUDA is asked for and missing."""
    ok = device == "cpu" or device == "cuda" or (device.startswith("cuda:") and device[5:].isdigit())
    if not ok:
        raise CadGraspError(f"--device {device}: use cpu, cuda or cuda:N")
    import torch

    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise CadGraspError(f"--device {device}: no CUDA device is available to torch here; use --device cpu")
        if ":" in device and int(device[5:]) >= torch.cuda.device_count():
            raise CadGraspError(
                f"--device {device}: only {torch.cuda.device_count()} CUDA device(s) here; use cuda:0 .. "
                f"cuda:{torch.cuda.device_count() - 1}"
            )
    return device


def int_at_least(lo: int) -> Callable[[str], int]:
    """argparse type: an integer >= ``lo`` (for flags that are not config fields)."""

    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {s!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {v}")
        return v

    parse.__name__ = f"integer >= {lo}"
    return parse


def float_above(lo: float) -> Callable[[str], float]:
    """argparse type: a finite number > ``lo``."""

    def parse(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {s!r}") from None
        if not v > lo or v == float("inf"):
            raise argparse.ArgumentTypeError(f"must be a finite number > {lo}, got {s}")
        return v

    return parse


class ProgressBar:
    """A tqdm bar on stderr driven through the :data:`ProgressFn` signature, so library jobs never import tqdm.

    ``bar(n_done, n_total, note)`` sets the bar to ``n_done`` of ``n_total`` (the total may change while the
    job learns it) with ``note`` shown after the counts. Use as a context manager to close it.

    The bar is drawn only on a terminal and only from the job's first report on, so an input error found before
    the job starts is the only thing on stderr; a job that fails mid-way clears its bar, leaving the one error
    line. Where stderr is not a terminal (a log file, a batch job) each item done is one plain line instead,
    ``desc: n/total unit, s elapsed[, note]``, with no carriage-return noise."""

    def __init__(self, total: int, desc: str, *, enabled: bool = True, unit: str = "it") -> None:
        self._total, self._desc, self._unit = total, desc, unit
        self._enabled = enabled and _isatty(sys.stderr)
        self._log = enabled and not self._enabled
        self._logged = -1
        self._t0 = time.perf_counter()
        self._bar = None

    def _start(self, total: int):
        from tqdm import tqdm

        return tqdm(total=total, desc=self._desc, unit=self._unit, file=sys.stderr, dynamic_ncols=True)

    def __call__(self, n_done: int, n_total: int, note: str = "") -> None:
        if self._log and n_done > 0 and n_done != self._logged:  # items done, not the job announcing its total
            self._logged = n_done
            tail = f", {note}" if note else ""
            elapsed = time.perf_counter() - self._t0
            print(f"{self._desc}: {n_done}/{n_total} {self._unit}, {elapsed:.0f} s{tail}", file=sys.stderr, flush=True)
        if not self._enabled:
            return
        if self._bar is None:
            self._bar = self._start(n_total)
        if n_total != self._bar.total:
            self._bar.total = n_total
        self._bar.n = n_done
        if note:
            self._bar.set_postfix_str(note, refresh=False)
        self._bar.refresh()

    def close(self, *, failed: bool = False) -> None:
        if self._bar is not None:
            if failed:
                self._bar.leave = False  # tqdm then erases the line
            self._bar.close()
            self._bar = None

    def __enter__(self) -> "ProgressBar":
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close(failed=exc_type is not None)


def _isatty(stream: object) -> bool:
    try:
        return bool(stream.isatty())  # type: ignore[attr-defined]
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def progress_bar(total: int, desc: str, *, enabled: bool = True, unit: str = "it") -> ProgressBar:
    """A progress callback for library jobs: ``progress(n_done: int, n_total: int, note: str) -> None``.

    Example: ``with progress_bar(0, "synth", enabled=not args.json, unit="scene") as bar:
    synthesize_dataset(..., progress=bar)``; the job calls ``progress(i, n, "")`` after each item. With
    ``enabled=False`` (``--json``) nothing is printed; with stderr not a terminal, one line per item done."""
    return ProgressBar(total, desc, enabled=enabled, unit=unit)


RAY_HELP = (
    'run the scenes as Ray tasks, one CPU each (the optional extra: pip install -e ".[ray]"): --ray alone joins '
    "this machine's running Ray instance or starts a private one for the job; --ray ADDRESS (HOST:PORT of a "
    "`ray start --head`, or auto) joins that cluster, whose nodes must see DIR at the same path (docs/cluster.md); "
    "the files are the same as without it; give it after DIR (default: off)"
)


def add_ray_flag(p: argparse.ArgumentParser) -> None:
    """``--ray [ADDRESS]`` of every long data job (:func:`executor_from_args` reads it)."""
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS", help=RAY_HELP)


def executor_from_args(args: argparse.Namespace, workers: int = 1):
    """The job's executor (:mod:`cadgrasp.data.executor`) from ``--ray`` (and ``workers`` local processes
    without it); a one-line error before any work when ``--ray`` is given and Ray is not installed."""
    from cadgrasp.data.executor import make_executor

    return make_executor(getattr(args, "ray", None), workers)


def dataset_folder(path: str | Path) -> Path:
    """The dataset folder ``path`` of a command that reads its scenes, or an error saying what the folder
    should hold and which command makes it (the CLI checks this before any work starts)."""
    from cadgrasp.data.layout import is_reserved

    root = Path(path)
    make = f"`cadgrasp scenes generate {path} --density dense --count N`"
    if not root.exists():
        raise CadGraspError(
            f"{path}: no such dataset folder; a dataset folder holds scene files <scene>.json, made by {make}"
        )
    if not root.is_dir():
        raise CadGraspError(
            f"{path}: is a file, a dataset folder is expected (scene files <scene>.json, made by {make})"
        )
    if not any(not is_reserved(p.name) for p in root.glob("*.json")):
        raise CadGraspError(f"{path}: the folder holds no scene files <scene>.json; make them with {make}")
    return root
