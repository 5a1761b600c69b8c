"""The run folder of ``cadgrasp bench main|ablation|runtime``: JSON (whole result, per scene, per grasp), the
tables as Markdown and the histogram pictures. Every file is written atomically."""

from pathlib import Path

import numpy as np

from cadgrasp.atomic import atomic_write_bytes, atomic_write_json
from cadgrasp.bench.main.report import PAPER, histogram_png, markdown_table, pct, success_cell
from cadgrasp.kinematics.hand_model import HandModel

MODES = ("protocol", "strict")


def provenance_md(r: dict) -> str:
    c, d, data, code = r["config"], r["device"], r["data"], r["code"]
    lines = [
        f"- benchmark `{r['benchmark']}` on `{c['dataset']}`: hand {c['hand']}, densities {', '.join(c['densities'])}, "
        f"{c['scenes_per_density'] or 'all'} scenes per density, {r['effective']['views_per_scene']} views per "
        f"scene, seeds {r['effective']['seeds']}",
        f"- device: {d['cpu']} ({d['cpu_count']} cores), torch {d['torch']} ({d['torch_threads']} threads), "
        f"mujoco {d['mujoco']}, torch device {d['device']}" + (f", {d['gpu']}" if "gpu" in d else ""),
        f"- code: git {code.get('revision')}" + (" (with uncommitted changes)" if code.get("dirty") else ""),
        f"- data: scenes+grasps sha256 {data['scenes_and_grasps_sha256'][:16]}, manifests "
        + ", ".join(f"{k} {v[:12]}" for k, v in data["manifests_sha256"].items()),
    ]
    for name, m in r.get("models", {}).items():
        lines.append(
            f"- {name} model: {m['path']}, sha256 {m['sha256'][:16]}, {m.get('steps')} steps ({m.get('preset')})"
        )
    if r.get("weights_note"):
        lines.append(f"- {r['weights_note']}")
    return "\n".join(lines) + "\n"


def main_md(r: dict) -> str:
    res, c = r["results"], r["config"]
    dens = list(c["densities"])
    paper = PAPER["main"].get(c["hand"], {})
    out = [f"# bench main ({c['hand']})\n", provenance_md(r)]
    for mode in MODES:
        out.append(f"\n## Success rate [%], {mode} mode (rate ± std over seeds (successes/grasps))\n\n")
        rows = []
        for row in r["effective"]["rows"]:
            rows.append([row] + [success_cell(res[d][mode].get(row)) for d in dens])
        if mode == "protocol":
            for row, v in paper.items():
                rows.append([f"paper: {row} (another benchmark)"] + [pct(v.get(d)) for d in dens])
        out.append(markdown_table(["row"] + dens, rows))
    out.append(f"\nPaper: {PAPER['benchmark']}. {PAPER['main_note']}.\n")
    pen = r.get("penetration", {})
    if pen:
        out.append("\n## Penetration depth at the grasp pose (hand vs scene, MuJoCo signed distance) [mm]\n\n")
        out.append(
            markdown_table(
                ["row", "n", "mean", "median", "max", "> 2 mm"],
                [
                    [
                        k,
                        str(v["n"]),
                        *(f"{v[x]:.2f}" for x in ("mean_mm", "median_mm", "max_mm")),
                        f"{100 * v['fraction_over_2mm']:.0f} %",
                    ]
                    if v["n"]
                    else [k, "0", "-", "-", "-", "-"]
                    for k, v in pen.items()
                ],
            )
        )
    div = r.get("thumb_diversity", {})
    if div:
        out.append("\n## Thumb-joint diversity (std [rad] / histogram entropy [bits, 10 bins] per thumb joint)\n\n")
        names = next((v["joints"] for v in div.values() if v.get("n")), [])
        rows = []
        for k, v in div.items():
            cells = (
                [f"{s:.2f} / {e:.2f}" for s, e in zip(v["std_rad"], v["entropy_bits"])]
                if v.get("n")
                else ["-"] * len(names)
            )
            rows.append([k, str(v.get("n", 0)), *cells])
        out.append(markdown_table(["row", "n", *names], rows))
    out.append(runtime_md(r.get("runtime", {})))
    return "".join(out)


def runtime_md(rt: dict) -> str:
    if not rt:
        return ""
    p = PAPER["runtime_s_per_grasp"]
    stages = ["wrist_pose_estimation", "ibs_generation", "ibs_ranking", "optimization", "total"]
    rows = []
    for row, v in rt.items():
        g = v["s_per_grasp"]
        rows.append(
            [f"{row} ({v['grasps']} grasps / {v['views']} views)"] + [f"{g[s]:.2f}" if s in g else "-" for s in stages]
        )
    rows.append([f"paper ({p['device']})"] + [f"{p[s]:.2f}" for s in stages])
    return "\n## Seconds per returned grasp per stage\n\n" + markdown_table(["row", *stages], rows)


def ablation_md(r: dict) -> str:
    res, c = r["results"], r["config"]
    dens = list(c["densities"])
    out = [f"# bench ablation ({c['hand']})\n", provenance_md(r), f"\nSwitches: {r['switches']}\n"]
    for mode in MODES:
        out.append(f"\n## Success rate [%], {mode} mode\n\n")
        out.append(
            markdown_table(
                ["variant"] + dens,
                [[v] + [success_cell(res[d][mode].get(v)) for d in dens] for v in r["effective"]["rows"]],
            )
        )
    a = PAPER["ablation"]
    out.append(f"\n## The paper's Table 3 ({a['density']} scenes; another benchmark)\n\n")
    yes = {True: "yes", False: "no"}
    out.append(
        markdown_table(
            ["IBS ranking", "grasp ranking", "decomposition", "success [%]"],
            [
                [yes[x["ibs_ranking"]], yes[x["grasp_ranking"]], yes[x["decomposition"]], pct(x["success_rate"])]
                for x in a["rows"]
            ],
        )
    )
    return "".join(out)


def _write_common(r: dict, out: Path, name: str, md: str) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    files = {"json": out / f"{name}.json", "grasps": out / f"{name}_grasps.json", "scenes": out / f"{name}_scenes.json"}
    files["markdown"] = out / f"{name}.md"
    atomic_write_json(files["grasps"], r["grasps"])
    atomic_write_json(files["scenes"], r["scenes"])
    atomic_write_bytes(files["markdown"], md.encode())
    return files


def _finish(r: dict, files: dict) -> dict:
    named = {k: str(v) for k, v in files.items()}
    atomic_write_json(files["json"], {k: v for k, v in r.items() if k != "grasps"} | {"files": named})
    return named


def write_main(r: dict, out: Path) -> dict:
    files = _write_common(r, out, "main", main_md(r))
    recs = r["grasps"]
    rows = r["effective"]["rows"]
    pen = {k: np.array([g["penetration_mm"] for g in recs if g["row"] == k and "penetration_mm" in g]) for k in rows}
    pen = {k: v for k, v in pen.items() if len(v)}
    if pen:
        files["penetration_png"] = histogram_png(
            pen,
            out / "penetration.png",
            "Penetration depth at the grasp pose (hand vs scene; >= 20 mm in the last bin)",
            "depth [mm]",
            np.arange(0, 21, 1.0),
        )
    hm = HandModel(r["config"]["hand"])
    lo, hi = hm.q_lower.numpy(), hm.q_upper.numpy()
    div = r.get("thumb_diversity", {})
    names = next((v["joints"] for v in div.values() if v.get("n")), [])
    for name in names:
        j = hm.spec.joint_index(name)
        series = {
            k: np.array([g["q"][j] for g in recs if g["row"] == k and g["grasp"]]) for k in ("cadgrasp", "one_stage")
        }
        series = {k: v for k, v in series.items() if len(v)}
        if series:
            files[f"thumb_{name}_png"] = histogram_png(
                series,
                out / f"thumb_{name}.png",
                f"Thumb joint {name}: predicted angles",
                "angle [rad]",
                np.linspace(lo[j], hi[j], 11),
            )
    return _finish(r, files)


def write_ablation(r: dict, out: Path) -> dict:
    return _finish(r, _write_common(r, out, "ablation", ablation_md(r)))


def write_runtime(r: dict, out: Path) -> dict:
    md = f"# bench runtime ({r['config']['hand']})\n" + provenance_md(r) + runtime_md(r["runtime"])
    return _finish(r, _write_common(r, out, "runtime", md))
