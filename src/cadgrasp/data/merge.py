"""``cadgrasp data merge SRC DEST``: bring the grasps of scenes synthesized in another folder into a dataset.

A set grows fastest when several machines (or background jobs) synthesize disjoint scenes at once, each in its own
folder holding copies of the dataset's scene files (no Ray needed). Merging copies each scene SRC finished
(``grasps/<scene>.npz`` and its manifest entry) into DEST when

- SRC made it with DEST's request or one DEST was grown from (``cadgrasp synth --grow``), by the config hashes
  of the two manifests: the same settings, so the merged folder is what one run in DEST would have written;
- its recorded outputs still hash as recorded in SRC, and the scene file it read is the one in DEST (the input
  hash), so the grasps belong to DEST's scene;
- DEST has not finished that scene itself (a scene DEST holds is left alone).

Everything else is reported per scene with the reason, never copied. Files are copied atomically, the manifest is
written last (with the summary recomputed), so an interrupted merge is rerun as it is.
"""

from pathlib import Path

from cadgrasp.atomic import atomic_write_bytes
from cadgrasp.data.jobs import file_sha256
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.errors import CadGraspError
from cadgrasp.formats.manifest import load_job_manifest, save_job_manifest


def merge_synth(src: str | Path, dest: str | Path, dry_run: bool = False) -> dict:
    """Merge the finished synth scenes of the folder ``src`` into the dataset folder ``dest`` (module docstring).
    Returns ``{"merged": [scene, ...], "kept": grasps merged, "refused": {scene: why}, "already": [...],
    "grasps": DEST's grasps after}``; ``dry_run`` checks and reports without writing."""
    ls, ld = DatasetLayout(Path(src)), DatasetLayout(Path(dest))
    for lay, what in ((ls, "SRC"), (ld, "DEST")):
        if not lay.manifest("synth").is_file():
            raise CadGraspError(
                f"{lay.manifest('synth')} not found: {what} {lay.root} has no synthesized grasps "
                "(run `cadgrasp synth DIR` there first)"
            )
    ms = load_job_manifest(ls.manifest("synth"), "synth")
    md = load_job_manifest(ld.manifest("synth"), "synth")
    if ms["job_version"] != md["job_version"]:
        raise CadGraspError(
            f"{ls.root} was synthesized by job version {ms['job_version']}, {ld.root} by {md['job_version']}: "
            "the same settings give other grasps there; synthesize the scenes in DEST instead"
        )
    known = {md["config_sha256"], *md.get("earlier_configs", {})}
    out: dict = {"merged": [], "kept": 0, "refused": {}, "already": []}
    for scene, entry in sorted(ms["scenes"].items()):
        if scene in md["scenes"]:
            out["already"].append(scene)
            continue
        sha = entry.get("config_sha256", ms["config_sha256"])
        why = _refusal(ls, ld, entry, sha, known)
        if why:
            out["refused"][scene] = why
            continue
        if not dry_run:
            for rel in entry["outputs"]:
                atomic_write_bytes(ld.root / rel, (ls.root / rel).read_bytes())
        merged = {k: v for k, v in entry.items() if k != "config_sha256"}
        if sha != md["config_sha256"]:  # made with a request DEST was grown from: say which
            merged["config_sha256"] = sha
        md["scenes"][scene] = merged
        out["merged"].append(scene)
        out["kept"] += int(entry.get("stats", {}).get("kept", 0))
    if out["merged"] and not dry_run:
        from cadgrasp.data.synth import synth_totals

        md["scenes"] = dict(sorted(md["scenes"].items()))
        md["summary"] = synth_totals({s: e["stats"] for s, e in md["scenes"].items()}, md["config"]["hand"])
        save_job_manifest(ld.manifest("synth"), md)
    out["grasps"] = sum(int(e.get("stats", {}).get("kept", 0)) for e in md["scenes"].values())
    return out


def _refusal(ls: DatasetLayout, ld: DatasetLayout, entry: dict, sha: str, known: set) -> str | None:
    """Why SRC's scene (its manifest ``entry``) cannot be merged into DEST (None: it can)."""
    if entry.get("status") != "done":
        return "not finished in SRC"
    if sha not in known:
        return (
            "made with settings DEST was never synthesized with (grow DEST to them with `cadgrasp synth DEST "
            "--grow ...` first, if they only grow its request)"
        )
    for rel, h in entry["outputs"].items():
        p = ls.root / rel
        if not p.is_file() or file_sha256(p) != h:
            return f"SRC's {rel} is missing or changed since SRC's manifest recorded it (rerun `cadgrasp synth SRC`)"
    for rel, h in entry["inputs"].items():
        p = ld.root / rel
        if not p.is_file():
            return f"DEST has no {rel} (copy the scene file there first)"
        if file_sha256(p) != h:
            return f"DEST's {rel} is not the scene SRC synthesized"
    return None
