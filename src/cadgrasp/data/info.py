"""What a dataset folder holds, read from its files (``cadgrasp data info DIR``; see ``docs/data.md``).

Everything is read, nothing is recomputed except the force-closure check of stored IBS labels:

- scenes and objects from the scene files (``<root>/<scene>.json``): density per scene from the scene's
  ``meta.density`` (else its name prefix ``<density>_``); an object is identified by its object set and id
  (``meta.object_set``/``meta.object_ids`` of generated scenes, else the mesh asset's ``<set>/<id>``, else
  the object's name within its scene);
- ``split`` from the generate jobs' resolved configs (``generate-<density>.config.json``), else the scenes'
  ``meta.split``;
- grasps, ``hand`` and the per-grasp verdicts from the grasp files' ``extras`` columns (written by
  :mod:`cadgrasp.data.synth`): ``contact_gap_max_m`` (per grasp, the largest |gap| of an active finger to the
  target, exact MuJoCo distance), ``held``, ``target_lifted`` (strict evaluation) and ``robust`` (wrist
  perturbation). A fraction is taken over the grasps whose file has the column; files without it are named in
  ``notes`` and a value no file holds is None (never guessed);
- ``ibs_valid_fraction``: the share of stored IBS labels (``ibs/<scene>.npz``) that pass the force-closure
  filter (:func:`cadgrasp.ibs.ranking.force_closure_score`, default :class:`FCConfig`) read against the
  complete-scene point set the labels were made from: ``ScenePoints(scene, labels.scene_points)
  .scene_set(grasp point xy)`` with the IBS job's stored ``IBSLabelConfig`` (the rule of
  ``cadgrasp.stage1.OracleStage1`` and ``bench oracle``'s ``complete`` source). None without IBS labels;
- ``synth_requests``: the synthesis requests of the grasp job's manifest and how many scenes each made (more
  than one once the folder was grown with ``cadgrasp synth --grow``);
- ``penetration_mm`` and ``self_penetration_mm`` (median, p90 over the grasps): the judge's grasp-pose check
  (``cadgrasp.sim_eval.pose_check``) of every stored grasp, measured now; ``gentle_squeeze_fraction``: the share
  of stored grasps that succeed in strict mode when the hand squeezes gently
  (:func:`cadgrasp.sim_eval.gentle_squeeze`), simulated now (``gentle_squeeze_fraction_before``: the same by the
  strict rule before the grasp-pose checks, what the squeeze alone costs). ``judge_bars`` checks the p90s
  against 1 mm.
  ``--no-physics`` skips all three (None).
"""

import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cadgrasp.data.layout import DENSITY_NAMES, DatasetLayout
from cadgrasp.errors import CadGraspError, ConfigError
from cadgrasp.ibs.ranking import FCConfig

INFO_KEYS = (
    "scenes",
    "objects",
    "grasps",
    "split",
    "hand",
    "densities",
    "contact_gap_mm",
    "held_fraction",
    "target_fraction",
    "robust_fraction",
    "ibs_valid_fraction",
    "penetration_mm",
    "self_penetration_mm",
    "gentle_squeeze_fraction",
)
"""The keys every report has (more follow: counts behind each fraction, ``notes``)."""

FRACTION_COLUMNS = {"held_fraction": "held", "target_fraction": "target_lifted", "robust_fraction": "robust"}
"""Report key -> the grasp files' extras column it is the mean of."""
GAP_COLUMN = "contact_gap_max_m"


@dataclass(frozen=True)
class InfoConfig:
    ibs: bool = True
    """Score every stored IBS label with the force-closure filter against its complete scene (about a second
    per scene with labels); --no-ibs reports ``ibs_valid_fraction`` as None."""
    physics: bool = True
    """Measure every stored grasp with the judge now: its grasp-pose penetration and self-penetration, and a strict
    simulation with a gentle squeeze (about 0.1 s per grasp on 2 cores); --no-physics reports them as None."""
    fc: FCConfig = field(default_factory=FCConfig)
    """The force-closure filter's settings (the defaults are the ones stage 2 and ``bench oracle`` use)."""

    def __post_init__(self) -> None:
        for k in ("ibs", "physics"):
            if not isinstance(getattr(self, k), bool):
                raise ConfigError("InfoConfig", k, getattr(self, k), "must be true or false")


def _density(name: str, meta: dict) -> str:
    d = meta.get("density")
    if isinstance(d, str):
        return d
    prefix = name.split("_", 1)[0]
    return prefix if prefix in DENSITY_NAMES else "other"


def _object_keys(scene) -> list[str]:
    meta = scene.meta or {}
    ids = meta.get("object_ids")
    if isinstance(ids, list) and len(ids) == len(scene.objects) and meta.get("object_set"):
        return [f"{meta['object_set']}/{i}" for i in ids]
    # a mesh of an object set is known by its ``<set>/<id>``; a hand-written object only by its scene
    return [getattr(o.asset, "asset_id", None) or f"{scene.name}/{o.name}" for o in scene.objects]


def _median_p90_mm(values_m: list[np.ndarray]) -> dict:
    v = np.concatenate(values_m) if values_m else np.zeros(0)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"median": None, "p90": None}
    return {"median": round(float(np.median(v)) * 1000, 3), "p90": round(float(np.percentile(v, 90)) * 1000, 3)}


def _generate_splits(layout: DatasetLayout, notes: list[str]) -> dict[str, str]:
    from cadgrasp.data.generate import GenerateConfig
    from cadgrasp.formats.manifest import load_job_config

    out = {}
    for job in layout.generate_jobs():
        try:
            out[job] = load_job_config(layout.config(job), GenerateConfig).split
        except (CadGraspError, OSError) as exc:
            notes.append(f"{layout.config(job).name} unreadable ({exc}); split taken from the scene files")
    return out


def _synth_requests(layout: DatasetLayout, notes: list[str]) -> list[dict]:
    """The synthesis requests the grasp files were made with (one, unless the folder was grown with
    ``cadgrasp synth --grow``): per request its config hash, the scenes it made and its growing fields."""
    from cadgrasp.data.synth import GROWING_FIELDS
    from cadgrasp.formats.manifest import load_job_manifest

    path = layout.manifest("synth")
    if not path.is_file():
        return []
    m = load_job_manifest(path, "synth")
    configs = {sha: e["config"] for sha, e in m.get("earlier_configs", {}).items()} | {m["config_sha256"]: m["config"]}
    made = Counter(e.get("config_sha256", m["config_sha256"]) for e in m["scenes"].values())
    repaired = Counter(e.get("config_sha256", m["config_sha256"]) for e in m["scenes"].values() if "repair" in e)
    out = [
        {"config_sha256": sha, "scenes": made[sha], "repaired": repaired[sha], "current": sha == m["config_sha256"]}
        | {k: configs[sha].get(k) for k in GROWING_FIELDS}
        for sha in configs
        if made[sha] or sha == m["config_sha256"]
    ]
    if "repair" in m:
        notes.append(
            f"grasps: {sum(repaired.values())} of {len(m['scenes'])} scenes made with an earlier request were brought "
            "under today's rules by `cadgrasp data repair` (grasps that fail them refined or dropped; docs/data.md)"
        )
    elif len(out) > 1:
        notes.append(
            "grasps: the folder was grown (`cadgrasp synth --grow`); "
            + "; ".join(
                f"{r['scenes']} scenes made with {'the current' if r['current'] else 'an earlier'} request "
                + ", ".join(f"{k} {r[k]}" for k in GROWING_FIELDS)
                for r in out
            )
        )
    return out


def _ibs_valid(layout: DatasetLayout, cfg: InfoConfig, scenes: dict, notes: list[str]) -> tuple[float | None, dict]:
    """(fraction of stored IBS passing the force-closure filter, counts); see the module docstring."""
    files = layout.list_ibs()
    counts = {"ibs": 0, "ibs_valid": 0, "ibs_files": len(files)}
    if not files:
        notes.append(f"ibs_valid_fraction: no IBS labels in {layout.ibs_dir} (make them with `cadgrasp ibs label DIR`)")
        return None, counts
    if not cfg.ibs:
        notes.append("ibs_valid_fraction: not computed (--no-ibs)")
        return None, counts
    from cadgrasp.data.ibs_labels import IBSDatasetConfig
    from cadgrasp.formats.ibs import load_ibs
    from cadgrasp.formats.manifest import load_job_config
    from cadgrasp.ibs.ranking import force_closure_score
    from cadgrasp.ibs.scene_points import ScenePoints

    if layout.config("ibs").is_file():
        labels = load_job_config(layout.config("ibs"), IBSDatasetConfig).labels
    else:
        labels = IBSDatasetConfig().labels
        notes.append(f"{layout.config('ibs')} missing: IBS scored against the default complete-scene point set")
    for f in files:
        if f.stem not in scenes:
            notes.append(f"{f.name}: no scene file {f.stem}.json; its IBS are not counted")
            continue
        items, _, _ = load_ibs(f)
        if not items:
            continue
        points = ScenePoints(scenes[f.stem], labels.scene_points)
        for ibs in items:
            counts["ibs"] += 1
            fc = force_closure_score(ibs, points.scene_set(ibs.T_table_ibs[:2, 3]), cfg.fc)
            counts["ibs_valid"] += bool(fc.valid)
    return (counts["ibs_valid"] / counts["ibs"] if counts["ibs"] else None), counts


def _judge_figures(layout: DatasetLayout, scenes: dict, cfg: InfoConfig, notes: list[str]) -> dict:
    """``penetration_mm``, ``self_penetration_mm`` and ``gentle_squeeze_fraction`` of every stored grasp (module
    docstring), and ``gentle_squeeze_counted``."""
    out = {"penetration_mm": None, "self_penetration_mm": None, "gentle_squeeze_fraction": None}
    if not cfg.physics:
        notes.append("penetration_mm, self_penetration_mm, gentle_squeeze_fraction: not measured (--no-physics)")
        return out
    from cadgrasp.sim_eval import EvalConfig, Evaluator, gentle_squeeze, legacy_rules

    pen, self_pen, gentle, gentle_before = [], [], [], []
    for name, g in layout.stored_grasps(list(scenes)):
        scene = scenes[name]
        ev = Evaluator(scene, g.hand, gentle_squeeze(EvalConfig(mode="strict")))
        for rec in ev.evaluate(g).records:  # the records carry the grasp-pose check
            pen.append(rec.grasp_penetration_m)
            self_pen.append(rec.self_penetration_m)
            gentle.append(rec.success)
        before = Evaluator(scene, g.hand, legacy_rules(gentle_squeeze(EvalConfig(mode="strict"))))
        gentle_before.extend(r.success for r in before.evaluate(g).records)
    if not pen:
        return out
    out["penetration_mm"] = _median_p90_mm([np.array(pen)])
    out["self_penetration_mm"] = _median_p90_mm([np.array(self_pen)])
    out["gentle_squeeze_fraction"] = float(np.mean(gentle))
    out["gentle_squeeze_fraction_before"] = float(np.mean(gentle_before))
    out["gentle_squeeze_counted"] = len(gentle)
    return out


def dataset_info(root: str | Path, config: InfoConfig | None = None) -> dict:
    """The report of the dataset folder ``root`` (keys :data:`INFO_KEYS`, then counts and ``notes``)."""
    from cadgrasp.formats import load_grasps, load_scene

    cfg = config or InfoConfig()
    t0 = time.perf_counter()
    layout = DatasetLayout(Path(root))
    notes: list[str] = []
    scenes = {p.stem: load_scene(p) for p in layout.scene_files()}
    densities: Counter = Counter()
    objects: set[str] = set()
    scene_splits: set[str] = set()
    for name, sc in scenes.items():
        densities[_density(name, sc.meta or {})] += 1
        objects.update(_object_keys(sc))
        if isinstance((sc.meta or {}).get("split"), str):
            scene_splits.add(sc.meta["split"])

    job_splits = _generate_splits(layout, notes)
    splits = sorted(set(job_splits.values()) | scene_splits) if job_splits else sorted(scene_splits)
    if not splits:
        split = None
        notes.append("split: no generate config and no scene records its split (hand-made scenes)")
    elif len(splits) == 1:
        split = splits[0]
    else:
        split = splits
        notes.append(f"split: the scenes draw from several object splits {splits}")

    hands: set[str] = set()
    n_grasps, scenes_with_grasps = 0, 0
    gaps: list[np.ndarray] = []
    cols: dict[str, list[np.ndarray]] = {c: [] for c in FRACTION_COLUMNS.values()}
    lacking: dict[str, list[str]] = {c: [] for c in (GAP_COLUMN, *FRACTION_COLUMNS.values())}
    by_density: Counter = Counter()
    by_set: Counter = Counter()
    for name in scenes:
        gf = layout.find_grasps(name)
        if gf is None:
            continue
        g = load_grasps(gf)
        meta = scenes[name].meta or {}
        by_density[_density(name, meta)] += len(g)
        by_set[str(meta.get("object_set") or "other")] += len(g)
        scenes_with_grasps += 1
        hands.add(g.hand)
        n_grasps += len(g)
        ex = g.extras or {}
        for c in lacking:
            if c not in ex:
                if len(g):
                    lacking[c].append(gf.name)
            elif c == GAP_COLUMN:
                gaps.append(np.asarray(ex[c], float))
            else:
                cols[c].append(np.asarray(ex[c]).astype(bool))
    for c, files in lacking.items():
        if files:
            shown = ", ".join(files[:3]) + (f" and {len(files) - 3} more" if len(files) > 3 else "")
            notes.append(
                f"{c}: not stored in {len(files)} grasp file(s) ({shown}; written before the column existed)"
                + ("; the value is over the other files" if (gaps if c == GAP_COLUMN else cols[c]) else "")
            )
    if not n_grasps:
        notes.append(f"no grasps in {layout.grasps_dir} (make them with `cadgrasp synth DIR`)")
    if len(hands) > 1:
        notes.append(f"hand: grasp files of several hands {sorted(hands)}; a dataset should hold one")

    report: dict = {
        "scenes": len(scenes),
        "objects": len(objects),
        "grasps": n_grasps,
        "split": split,
        "hand": (sorted(hands)[0] if len(hands) == 1 else sorted(hands)) if hands else None,
        "densities": {d: densities[d] for d in (*DENSITY_NAMES, *sorted(set(densities) - set(DENSITY_NAMES)))},
        "contact_gap_mm": _median_p90_mm(gaps),
    }
    counted = {}
    for key, c in FRACTION_COLUMNS.items():
        v = np.concatenate(cols[c]) if cols[c] else np.zeros(0, bool)
        report[key] = float(v.mean()) if len(v) else None
        counted[c] = int(len(v))
    ibs_frac, ibs_counts = _ibs_valid(layout, cfg, scenes, notes)
    report["ibs_valid_fraction"] = ibs_frac
    report.update(_judge_figures(layout, scenes, cfg, notes))
    report["grasps_by_density"] = {
        d: by_density[d] for d in (*DENSITY_NAMES, *sorted(set(by_density) - set(DENSITY_NAMES)))
    }
    report["grasps_by_object_set"] = dict(sorted(by_set.items()))
    report["object_instances"] = sum(len(sc.objects) for sc in scenes.values())
    report["scenes_with_grasps"] = scenes_with_grasps
    report["grasps_counted"] = {GAP_COLUMN: int(sum(len(x) for x in gaps)), **counted}
    report.update(ibs_counts)
    report["attempts"] = attempts_summary(layout)
    report["generate_jobs"] = sorted(job_splits)
    report["synth_requests"] = _synth_requests(layout, notes)
    report["root"] = str(layout.root)
    report["wall_s"] = round(time.perf_counter() - t0, 3)
    report["notes"] = notes
    report["issue12_bars"] = data_bars(report)
    report["judge_bars"] = judge_bars(report)
    report["growth_bars"] = growth_bars(report)
    return report


def attempts_summary(layout: DatasetLayout) -> dict | None:
    """The critic's data (``attempts/``, :mod:`cadgrasp.data.attempts`) per IBS source: attempts, IBS, the strict and
    protocol success of all attempts, of stage 2's lowest-energy particle and of the best of the k; None without."""
    from cadgrasp.formats.attempts import load_attempts

    files = sorted(layout.attempts_dir.glob("*.npz")) if layout.attempts_dir.is_dir() else []
    if not files:
        return None
    per: dict[str, dict[str, list]] = {}
    for f in files:
        a, _ = load_attempts(f)
        for src in np.unique(a["source"]):
            m = a["source"] == src
            d = per.setdefault(str(src), {"strict": [], "protocol": [], "energy_pick": [], "best": [], "reasons": []})
            d["strict"].append(a["strict"][m])
            d["protocol"].append(a["protocol"][m])
            d["reasons"].append(a["reason_strict"][m])
            for i in np.unique(a["ibs"][m]):
                g = m & (a["ibs"] == i)
                j = np.flatnonzero(g)[np.argmin(a["energy"][g])]
                d["energy_pick"].append((a["strict"][j], a["protocol"][j]))
                d["best"].append((a["strict"][g].any(), a["protocol"][g].any()))
    out: dict = {"scenes": len(files), "sources": {}}
    for src, d in per.items():
        st, pr = np.concatenate(d["strict"]), np.concatenate(d["protocol"])
        ep, best = np.asarray(d["energy_pick"], bool), np.asarray(d["best"], bool)
        out["sources"][src] = {
            "attempts": int(len(st)),
            "ibs": int(len(ep)),
            "strict": float(st.mean()),
            "protocol": float(pr.mean()),
            "lowest_energy_strict": float(ep[:, 0].mean()),
            "lowest_energy_protocol": float(ep[:, 1].mean()),
            "best_of_k_strict": float(best[:, 0].mean()),
            "best_of_k_protocol": float(best[:, 1].mean()),
            "failures_strict": dict(Counter(r for r in np.concatenate(d["reasons"]) if r)),
        }
    return out


DATA_BARS = {
    "contact_gap_median_mm_max": 2.0,
    "contact_gap_p90_mm_max": 4.0,
    "fraction_min": 1.0,
    "ibs_valid_fraction_min": 0.9,
    "train": {"scenes_min": 100, "grasps_min": 5000},
    "test": {"scenes_min": 30, "scenes_per_density_min": 10},
}
"""The data bars on a dataset: contact gaps, held / target / robust fractions, IBS validity, and the counts of
``data/train`` (split ``train``) and ``data/test`` (split ``test``)."""


def data_bars(report: dict) -> dict:
    """Each of the data bars (:data:`DATA_BARS`) beside the report's value: ``{name: {"value", "bar", "met"}}``
    (``met`` None where the value is missing); the counts only for a ``train`` or ``test`` split."""
    b = DATA_BARS
    gap = report.get("contact_gap_mm") or {}

    def check(value, bar, ok):
        return {"value": value, "bar": bar, "met": None if value is None else bool(ok(value, bar))}

    le, ge = (lambda v, t: v <= t), (lambda v, t: v >= t)
    out = {
        "contact_gap_median_mm": check(gap.get("median"), b["contact_gap_median_mm_max"], le),
        "contact_gap_p90_mm": check(gap.get("p90"), b["contact_gap_p90_mm_max"], le),
        **{k: check(report.get(k), b["fraction_min"], ge) for k in ("held_fraction", "target_fraction")},
        "ibs_valid_fraction": check(report.get("ibs_valid_fraction"), b["ibs_valid_fraction_min"], ge),
    }
    split = report.get("split")
    if split == "train":
        out["scenes"] = check(report.get("scenes"), b["train"]["scenes_min"], ge)
        out["grasps"] = check(report.get("grasps"), b["train"]["grasps_min"], ge)
    elif split == "test":
        out["scenes"] = check(report.get("scenes"), b["test"]["scenes_min"], ge)
        per = report.get("densities") or {}
        least = min((per.get(d, 0) for d in DENSITY_NAMES), default=None)
        out["scenes_per_density"] = check(least, b["test"]["scenes_per_density_min"], ge)
    return out


JUDGE_BARS = {"penetration_p90_mm_max": 1.0, "self_penetration_p90_mm_max": 1.0, "test_grasps_min": 500}
"""The data bars of the judge's grasp-pose check: stored grasps penetrate neither the scene nor themselves (p90
<= 1 mm), and a ``test`` split keeps >= 500 of them."""


def judge_bars(report: dict) -> dict:
    """:data:`JUDGE_BARS` beside the report's values (``met`` None where not measured)."""
    out = {}
    for key, bar in (
        ("penetration_mm", "penetration_p90_mm_max"),
        ("self_penetration_mm", "self_penetration_p90_mm_max"),
    ):
        v = (report.get(key) or {}).get("p90")
        out[key.replace("_mm", "_p90_mm")] = {
            "value": v,
            "bar": JUDGE_BARS[bar],
            "met": None if v is None else v <= JUDGE_BARS[bar],
        }
    if report.get("split") == "test":
        n = report.get("grasps")
        out["grasps"] = {"value": n, "bar": JUDGE_BARS["test_grasps_min"], "met": n >= JUDGE_BARS["test_grasps_min"]}
    return out


GROWTH_BARS = {"train_grasps_min": 15000, "dense_share_min": 0.25, "household_share_min": 0.25}
"""The grown training data: a ``train`` split holds >= 15,000 grasps, >= 25 % of them in dense scenes and >= 25 % on
the household-like objects (``household``)."""


def growth_bars(report: dict) -> dict:
    """:data:`GROWTH_BARS` beside a ``train`` report's values (empty for other splits)."""
    if report.get("split") != "train":
        return {}
    n = report.get("grasps") or 0
    share = lambda k, key: round((report.get(k) or {}).get(key, 0) / n, 4) if n else None  # noqa: E731
    b = GROWTH_BARS
    rows = {
        "grasps": (n, b["train_grasps_min"]),
        "dense_share": (share("grasps_by_density", "dense"), b["dense_share_min"]),
        "household_share": (share("grasps_by_object_set", "household"), b["household_share_min"]),
    }
    return {k: {"value": v, "bar": bar, "met": None if v is None else v >= bar} for k, (v, bar) in rows.items()}


def info_table(report: dict) -> str:
    """The report as a short two-column table (what ``cadgrasp data info`` prints without ``--json``)."""

    def show(v: object) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.3f}"
        if isinstance(v, dict):
            return ", ".join(f"{k} {show(x)}" for k, x in v.items())
        if isinstance(v, list):
            return ", ".join(map(str, v))
        return str(v)

    rows = [(k, show(report[k])) for k in INFO_KEYS]
    rows.append(("ibs", f"{report['ibs_valid']} valid of {report['ibs']}"))
    att = report.get("attempts")
    if att:
        for src, v in att["sources"].items():
            rows.append((
                f"attempts {src}",
                f"{v['attempts']} of {v['ibs']} IBS in {att['scenes']} scenes: strict {v['strict']:.1%} (lowest "
                f"energy {v['lowest_energy_strict']:.1%}, best of k {v['best_of_k_strict']:.1%})",
            ))  # fmt: skip
    bars = report.get("issue12_bars") or {}
    missed = [k for k, v in bars.items() if v["met"] is False]
    rows.append(("data bars", "all met" if not missed else "NOT met: " + ", ".join(missed)))
    judge = report.get("judge_bars") or {}
    missed = [k for k, v in judge.items() if v["met"] is False]
    rows.append(("judge bars", "all met" if not missed else "NOT met: " + ", ".join(missed)))
    growth = report.get("growth_bars") or {}
    if growth:
        rows.append(("grasps by density", show(report.get("grasps_by_density"))))
        rows.append(("grasps by object set", show(report.get("grasps_by_object_set"))))
        rows.append((
            "growth bars",
            ", ".join(
                f"{k} {show(v['value'])} ({'met' if v['met'] else 'NOT met'}: >= {v['bar']})" for k, v in growth.items()
            ),
        ))  # fmt: skip
    w = max(len(k) for k, _ in rows)
    lines = [f"{report['root']}"] + [f"  {k.ljust(w)}  {v}" for k, v in rows]
    lines += [f"  note: {n}" for n in report["notes"]]
    return "\n".join(lines)
