"""The metrics log of a training run: ``RUN/metrics.jsonl``, one JSON object per logged step.

Each line: ``{"step", "lr", "loss", <other loss terms>, "samples_per_s", "elapsed_s"}`` (loss terms are the
means over the steps since the previous line). Lines are appended and flushed as training goes, so a crash
loses at most the line being written; a resumed run first drops the lines past its checkpoint
(:func:`truncate_after`), so its log equals an uninterrupted run's.
"""

import json
import math
from pathlib import Path
from typing import Any

from cadgrasp.atomic import atomic_write_bytes

NON_LOSS_FIELDS = frozenset({"step", "epoch", "lr", "grad_norm", "nonfinite_grad_steps", "samples_per_s", "elapsed_s"})
"""Fields of a row that are not loss terms (everything else is one)."""


def _clean(v: Any) -> Any:
    # JSON has no NaN/inf: a diverged loss is logged as null rather than an unreadable line.
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


class MetricsLog:
    """Appends rows to a JSONL file (opened per row: a long run keeps no file handle between logs)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def append(self, row: dict[str, Any]) -> None:
        line = json.dumps({k: _clean(v) for k, v in row.items()}, allow_nan=False)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write(line + "\n")
            f.flush()


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a metrics log, in file order; a torn or unreadable line (a crash mid-write) is skipped."""
    path = Path(path)
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and isinstance(row.get("step"), int):
            rows.append(row)
    return rows


def truncate_after(path: str | Path, step: int) -> list[dict[str, Any]]:
    """Keep only the rows with ``step <= step`` (rewritten atomically); returns them."""
    rows = [r for r in read_metrics(path) if r["step"] <= step]
    if Path(path).exists() or rows:
        atomic_write_bytes(Path(path), "".join(json.dumps(r) + "\n" for r in rows).encode())
    return rows
