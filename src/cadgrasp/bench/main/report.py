"""What ``cadgrasp bench main|ablation|runtime`` write beside their numbers: provenance (git revision, data hash,
model checksums), the paper's numbers (another benchmark), Markdown tables and the histogram pictures."""

import hashlib
import io
import math
import subprocess
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from cadgrasp.atomic import atomic_write_bytes
from cadgrasp.data.layout import DatasetLayout

PAPER_BENCHMARK = (
    "the paper's numbers: GraspNet-1Billion test scenes (90 dense / 180 random / 180 loose, 256 views each) "
    "simulated in IsaacGym, models trained on 7,600 scenes: another benchmark, printed beside ours, not comparable "
    "number for number"
)
PAPER = {
    "benchmark": PAPER_BENCHMARK,
    "main": {
        "leap": {
            "cadgrasp": {"dense": 0.865, "random": 0.855, "loose": 0.801},
            "one_stage": {"dense": 0.833, "random": 0.795, "loose": 0.739},
        },
        "allegro": {"cadgrasp": {"dense": 0.776, "random": 0.750, "loose": 0.749}},
    },
    "main_note": "Table 1, GraspNet-1Billion columns; one_stage = DexGraspNet 2.0 (ratio 1/1000); protocol mode only",
    "ablation": {
        "density": "dense",
        "rows": [
            {"ibs_ranking": False, "grasp_ranking": False, "decomposition": True, "success_rate": 0.731},
            {"ibs_ranking": False, "grasp_ranking": True, "decomposition": False, "success_rate": 0.538},
            {"ibs_ranking": False, "grasp_ranking": True, "decomposition": True, "success_rate": 0.839},
            {"ibs_ranking": True, "grasp_ranking": False, "decomposition": False, "success_rate": 0.269},
            {"ibs_ranking": True, "grasp_ranking": False, "decomposition": True, "success_rate": 0.757},
            {"ibs_ranking": True, "grasp_ranking": True, "decomposition": False, "success_rate": 0.561},
            {"ibs_ranking": True, "grasp_ranking": True, "decomposition": True, "success_rate": 0.865},
        ],
    },
    "runtime_s_per_grasp": {
        "wrist_pose_estimation": 1.38,
        "ibs_generation": 1.39,
        "ibs_ranking": 0.71,
        "optimization": 3.03,
        "total": 6.51,
        "device": "one NVIDIA RTX 4090, mean of 50 runs",
    },
}
"""The paper's Tables 1, 3 and the runtime table (fractions, seconds)."""


# ---------------------------------------------------------------------------------------------- provenance
def git_revision(where: Path) -> dict:
    """The git commit of the checkout holding ``where`` and whether its tracked files differ from it."""

    def git(*args: str) -> str | None:
        try:
            r = subprocess.run(["git", *args], cwd=where, capture_output=True, text=True, timeout=20)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return r.stdout.strip() if r.returncode == 0 else None

    rev = git("rev-parse", "HEAD")
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return {"revision": rev, "dirty": None if dirty is None else bool(dirty)}


def data_version(layout: DatasetLayout, scene_files: list[Path]) -> dict:
    """Hashes of what the benchmark read: the job manifests of the folder and the used scene and grasp files."""
    root = layout.root
    manifests = {}
    for p in sorted(list(root.glob("*.manifest.json")) + list(root.glob("*/manifest.json"))):
        manifests[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    h = hashlib.sha256()
    for f in sorted(scene_files):
        h.update(f.name.encode() + b"\0" + hashlib.sha256(f.read_bytes()).digest())
        g = layout.find_grasps(f.stem)
        if g is not None:
            h.update(g.name.encode() + b"\0" + hashlib.sha256(g.read_bytes()).digest())
    return {
        "folder": str(root),
        "scenes_and_grasps_sha256": h.hexdigest(),
        "manifests_sha256": manifests,
        "git": git_revision(root if root.is_dir() else Path.cwd()),
    }


def code_version() -> dict:
    return git_revision(Path(__file__).resolve().parent)


# ---------------------------------------------------------------------------------------------- markdown
def pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def success_cell(r: dict | None) -> str:
    """``rate ± std (successes/n)`` in percent; ``-`` with the note for a row without grasps."""
    if r is None or r.get("success_rate") is None:
        return "- (" + (r or {}).get("note", "no grasps") + ")"
    std = r.get("std_over_seeds")
    spread = f" ± {100 * std:.1f}" if std is not None else ""
    return f"{pct(r['success_rate'])}{spread} ({r['n_success']}/{r['n_grasps']})"


# ---------------------------------------------------------------------------------------------- pictures
COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189)]


def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:
        return ImageFont.load_default()


def histogram_png(
    series: dict[str, np.ndarray],
    path: Path,
    title: str,
    xlabel: str,
    bins: np.ndarray,
    size: tuple[int, int] = (720, 420),
) -> Path:
    """Side-by-side bars of the fraction of each series' values per bin (values beyond the edges go to the end
    bins), drawn with Pillow; one colour per series, legend with counts."""
    W, H = size
    left, right, top, bottom = 60, 20, 40, 60
    img = Image.new("RGB", size, "white")
    d = ImageDraw.Draw(img)
    f, fs = _font(14), _font(11)
    d.text((left, 10), title, fill="black", font=f)
    nb = len(bins) - 1
    fracs = {}
    for name, v in series.items():
        v = np.clip(np.asarray(v, dtype=float), bins[0], bins[-1])
        c, _ = np.histogram(v, bins=bins)
        fracs[name] = c / max(len(v), 1)
    ymax = max([float(x.max()) for x in fracs.values() if len(x)] + [0.05])
    ymax = math.ceil(ymax * 10) / 10
    pw, ph = W - left - right, H - top - bottom
    d.line([(left, top), (left, top + ph), (left + pw, top + ph)], fill="black")
    for k in range(6):
        y = top + ph - ph * k / 5
        d.line([(left - 4, y), (left, y)], fill="black")
        d.text((8, y - 6), f"{ymax * k / 5:.2f}", fill="black", font=fs)
    bw = pw / nb
    n = max(len(fracs), 1)
    for j, (name, fr) in enumerate(fracs.items()):
        col = COLORS[j % len(COLORS)]
        for i, v in enumerate(fr):
            x0 = left + i * bw + j * bw / n + 1
            d.rectangle([x0, top + ph - ph * v / ymax, x0 + bw / n - 2, top + ph], fill=col)
        d.rectangle([W - 200, top + 18 * j, W - 188, top + 12 + 18 * j], fill=col)
        d.text((W - 182, top + 18 * j), f"{name} (n = {len(series[name])})", fill="black", font=fs)
    step = max(1, nb // 8)
    for i in range(0, nb + 1, step):
        x = left + i * bw
        d.line([(x, top + ph), (x, top + ph + 4)], fill="black")
        d.text((x - 10, top + ph + 8), f"{bins[i]:.3g}", fill="black", font=fs)
    d.text((left + pw / 2 - 60, H - 22), xlabel, fill="black", font=f)
    d.text((8, top - 20), "fraction", fill="black", font=fs)
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    atomic_write_bytes(Path(path), buf.getvalue())
    return Path(path)
