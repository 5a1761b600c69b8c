"""The loss-curve picture of a training run (``RUN/loss.png``), drawn with Pillow alone.

Every logged loss term is one line over the step, on a log-scale y axis (decade ticks, labelled 10^k),
with labelled axes, a legend and a title. Terms with a value <= 0 cannot be drawn on a log axis; they are
listed in the legend as "not drawn".
"""

import io
import math
from pathlib import Path
from typing import Any

from PIL import Image, ImageDraw, ImageFont

from cadgrasp.atomic import atomic_write_bytes
from cadgrasp.training.metrics_log import NON_LOSS_FIELDS as SKIP

COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75), (227, 119, 194)]


def _font(size: int) -> "ImageFont.ImageFont | ImageFont.FreeTypeFont":
    try:
        return ImageFont.load_default(size=size)  # Pillow >= 10.1: a scalable font
    except TypeError:
        return ImageFont.load_default()


def _nice_step(span: float | int, target: int = 6) -> float:
    raw = max(span, 1e-12) / target
    mag = 10 ** math.floor(math.log10(raw))
    return float(next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw))


def loss_terms(rows: list[dict[str, Any]]) -> list[str]:
    """The loss-term names of the rows, ``loss`` first, then in first-seen order."""
    names: list[str] = []
    for r in rows:
        names += [
            k for k, v in r.items() if k not in SKIP and k not in names and isinstance(v, (int, float, type(None)))
        ]
    return sorted(names, key=lambda n: n != "loss")


def plot_loss_curves(rows: list[dict[str, Any]], path: str | Path, title: str = "", size=(900, 540)) -> Path:
    """Draw the loss terms of metrics-log ``rows`` against their step to PNG ``path`` (atomic); returns it."""
    W, H = size
    left, right, top, bottom = 90, 200, 44, 64
    img = Image.new("RGB", (W, H), "white")
    d = ImageDraw.Draw(img)
    font, small = _font(15), _font(12)
    d.text((left, 12), title or "training loss", fill="black", font=font)
    x0, x1, y0, y1 = left, W - right, top, H - bottom  # plot box (y0 top)

    terms = loss_terms(rows)
    series = {t: [(r["step"], r.get(t)) for r in rows if isinstance(r.get(t), (int, float))] for t in terms}
    drawable = {t: s for t, s in series.items() if s and all(v > 0 for _, v in s)}
    values = [v for s in drawable.values() for _, v in s]
    steps = [r["step"] for r in rows] or [0, 1]
    smin, smax = min(0, min(steps)), max(max(steps), 1)
    lo = math.floor(math.log10(min(values))) if values else -1
    hi = math.ceil(math.log10(max(values))) if values else 1
    if hi <= lo:
        hi = lo + 1

    def px(step: float | int) -> float:
        return x0 + (step - smin) / (smax - smin) * (x1 - x0)

    def py(v: float | int) -> float:
        return y1 - (math.log10(v) - lo) / (hi - lo) * (y1 - y0)

    # y ticks: every decade, and 2 and 5 when the axis spans few decades.
    for k in range(lo, hi + 1):
        for m in (1, 2, 5) if hi - lo <= 3 else (1,):
            v = m * 10.0**k
            if not 10.0**lo <= v <= 10.0**hi:
                continue
            y = py(v)
            d.line([x0, y, x1, y], fill=(225, 225, 225) if m == 1 else (242, 242, 242))
            d.line([x0 - 5, y, x0, y], fill="black")
            label = f"1e{k}" if m == 1 else f"{m}e{k}"
            tw = d.textlength(label, font=small)
            d.text((x0 - 8 - tw, y - 7), label, fill="black", font=small)
    # x ticks at a nice spacing.
    dx = _nice_step(smax - smin)
    t = math.ceil(smin / dx) * dx
    while t <= smax + 1e-9:
        x = px(t)
        d.line([x, y1, x, y1 + 5], fill="black")
        label = f"{t:g}"
        d.text((x - d.textlength(label, font=small) / 2, y1 + 8), label, fill="black", font=small)
        t += dx
    d.text(((x0 + x1) / 2 - 15, H - 30), "step", fill="black", font=font)
    ylab = Image.new("RGB", (220, 20), "white")
    ImageDraw.Draw(ylab).text((0, 0), "loss (log scale)", fill="black", font=font)
    ylab = ylab.rotate(90, expand=True)
    img.paste(ylab, (8, int((y0 + y1) / 2 - 110)))

    for i, (term, pts) in enumerate(series.items()):
        color = COLORS[i % len(COLORS)]
        ly = y0 + 8 + 20 * i
        note = "" if term in drawable else " (<= 0, not drawn)"
        d.line([x1 + 12, ly + 7, x1 + 36, ly + 7], fill=color, width=3 if term == "loss" else 2)
        d.text((x1 + 42, ly), term + note, fill="black", font=small)
        if term not in drawable:
            continue
        xy = [(px(s), py(v)) for s, v in pts]
        if len(xy) == 1:
            x, y = xy[0]
            d.ellipse([x - 3, y - 3, x + 3, y + 3], fill=color)
        else:
            d.line(xy, fill=color, width=3 if term == "loss" else 2)
    d.rectangle([x0, y0, x1, y1], outline="black")  # last: the grid lines would cover it
    buf = io.BytesIO()
    img.save(buf, format="PNG", compress_level=1)  # level 6 takes ~5x longer, for a picture redrawn per checkpoint
    atomic_write_bytes(Path(path), buf.getvalue())
    return Path(path)
