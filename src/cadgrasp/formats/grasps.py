"""Grasp files: ``grasps.json`` (readable) and ``.npz`` (bulk), format ``cadgrasp.grasps`` v1.

Per grasp: ``T_table_wrist`` (4x4 pose of the hand's root body in the table frame, metres),
joints by name (radians), optional score and target object. See ``docs/formats.md``.
"""

import io
from pathlib import Path

import numpy as np

from cadgrasp.errors import CadGraspError, FormatError
from cadgrasp.formats._io import (
    array_field,
    atomic_write_bytes,
    atomic_write_json,
    check_format,
    finite_array,
    finite_float,
    read_json,
    read_npz,
    reading,
    require,
    scalar,
)
from cadgrasp.geometry.rotations import check_rigid
from cadgrasp.kinematics.registry import get_hand
from cadgrasp.structures import GraspSet
from cadgrasp.units import MAX_GRASP_TRANSLATION_M, millimetres_message

FORMAT = "cadgrasp.grasps"
VERSION = 1
MAX_TRANSLATION_M = MAX_GRASP_TRANSLATION_M


def validate_grasp_set(g: GraspSet, where: str = "grasps") -> GraspSet:
    """Check shapes, finiteness, rotations, units; reorder joints to the hand's order."""
    try:
        spec = get_hand(g.hand)
    except CadGraspError as exc:
        raise FormatError(f"{where}: {exc}") from None
    n = len(g)
    T = finite_array(g.T_table_wrist, (n, 4, 4), f"{where}.T_table_wrist")
    q = finite_array(g.q, (n, len(g.joint_names)), f"{where}.q")
    if tuple(g.joint_names) != spec.joint_names:
        q = (
            np.stack([spec.q_from_dict(dict(zip(g.joint_names, row)), f"{where}.joints") for row in q])
            if n
            else (np.zeros((0, spec.num_joints)))
        )
    for i in range(n):
        w = f"{where}[{i}].T_table_wrist"
        check_rigid(T[i], w, max_translation_m=MAX_TRANSLATION_M)
        big = np.abs(q[i]) > 2 * np.pi
        if big.any():
            j = spec.joint_names[int(np.argmax(big))]
            raise FormatError(f"{where}[{i}].joints.{j} = {q[i][big][0]} looks like degrees; angles are radians")
    score = None if g.score is None else finite_array(g.score, (n,), f"{where}.score")
    target = None if g.target is None else list(g.target)
    if target is not None and len(target) != n:
        raise FormatError(f"{where}.target: expected {n} entries, got {len(target)}")
    point = None if g.point is None else finite_array(g.point, (n, 3), f"{where}.point")
    if point is not None and np.any(np.abs(point) > MAX_TRANSLATION_M):
        raise FormatError(millimetres_message(f"{where}.point", "a grasp point", "use metres"))
    return GraspSet(spec.name, spec.joint_names, T, q, score, target, point, _valid_extras(g.extras, n, where))


def _valid_extras(extras: dict, n: int, where: str) -> dict[str, np.ndarray]:
    out = {}
    for k, v in (extras or {}).items():
        if not isinstance(k, str) or not k.isidentifier():
            raise FormatError(f"{where}.extras: column name {k!r} must be an identifier")
        a = np.asarray(v)
        if a.shape != (n,):
            raise FormatError(f"{where}.extras.{k}: expected shape ({n},), got {a.shape}")
        if a.dtype.kind not in "biufU":
            raise FormatError(f"{where}.extras.{k}: columns hold bool, int, float or str, got {a.dtype}")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise FormatError(f"{where}.extras.{k}: NaN or infinite values")
        out[k] = a
    return out


def _from_json(obj: dict, where: str) -> GraspSet:
    check_format(obj, FORMAT, (VERSION,), where)
    hand = require(obj, "hand", where)
    try:
        spec = get_hand(hand)
    except CadGraspError as exc:
        raise FormatError(f"{where}.hand: {exc}") from None
    items = require(obj, "grasps", where)
    if not isinstance(items, list):
        raise FormatError(f"{where}.grasps: expected a list")
    Ts, qs, scores, targets, points, extras = [], [], [], [], [], []
    for i, it in enumerate(items):
        w = f"{where}.grasps[{i}]"
        if not isinstance(it, dict):
            raise FormatError(f"{w}: expected an object with 'T_table_wrist' and 'joints'")
        if it.get("score") is not None:
            finite_float(it["score"], f"{w}.score")
        if it.get("target") is not None and not isinstance(it["target"], str):
            raise FormatError(f"{w}.target: expected an object name (string), got {it['target']!r}")
        Ts.append(finite_array(require(it, "T_table_wrist", w), (4, 4), f"{w}.T_table_wrist"))
        joints = require(it, "joints", w)
        if not isinstance(joints, dict):
            raise FormatError(f"{w}.joints: expected an object mapping joint name -> angle [rad]")
        try:
            qs.append(
                spec.q_from_dict({k: finite_float(v, f"{w}.joints.{k}") for k, v in joints.items()}, f"{w}.joints")
            )
        except FormatError:
            raise  # already names the field
        except CadGraspError as exc:
            raise FormatError(f"{w}.joints: {exc}") from None
        scores.append(it.get("score"))
        targets.append(it.get("target"))
        points.append(it.get("point"))
        extras.append(it.get("extras", {}))
    n = len(items)
    has_score = any(s is not None for s in scores)
    if has_score and any(s is None for s in scores):
        raise FormatError(f"{where}: either every grasp has a 'score' or none does")
    g = GraspSet(
        spec.name,
        spec.joint_names,
        np.array(Ts).reshape(n, 4, 4),
        np.array(qs).reshape(n, spec.num_joints),
        np.array(scores, dtype=float) if has_score else None,
        targets if any(t is not None for t in targets) else None,
        None if all(p is None for p in points) else _all_points(points, where),
        _json_extras(extras, where),
    )
    return validate_grasp_set(g, where)


def _json_extras(per_grasp: list, where: str) -> dict[str, np.ndarray]:
    if not any(per_grasp):
        return {}
    keys = set(per_grasp[0]) if isinstance(per_grasp[0], dict) else set()
    for i, e in enumerate(per_grasp):
        if not isinstance(e, dict) or set(e) != keys:
            raise FormatError(f"{where}.grasps[{i}].extras: every grasp needs the same extras columns {sorted(keys)}")
    return {k: np.array([e[k] for e in per_grasp]) for k in sorted(keys)}


def _all_points(points: list, where: str) -> np.ndarray:
    if any(p is None for p in points):
        raise FormatError(f"{where}: either every grasp has a 'point' or none does")
    return np.stack([finite_array(p, (3,), f"{where}.grasps[{i}].point") for i, p in enumerate(points)])


def _to_json(g: GraspSet) -> dict:
    spec = get_hand(g.hand)
    items = []
    for i in range(len(g)):
        it: dict = {"T_table_wrist": np.round(g.T_table_wrist[i], 9).tolist(), "joints": spec.q_to_dict(g.q[i])}
        if g.score is not None:
            it["score"] = float(g.score[i])
        if g.target is not None and g.target[i] is not None:
            it["target"] = g.target[i]
        if g.point is not None:
            it["point"] = np.round(g.point[i], 9).tolist()
        if g.extras:
            it["extras"] = {k: v[i].item() for k, v in g.extras.items()}
        items.append(it)
    return {"format": FORMAT, "version": VERSION, "hand": g.hand, "units": "m, rad", "grasps": items}


def load_grasps(path: str | Path) -> GraspSet:
    """Load ``.json`` or ``.npz`` grasps, validated, joints in the hand's order."""
    path = Path(path)
    where = str(path)
    fix = "regenerate it (cadgrasp synth) or fix it against docs/formats.md (cadgrasp.grasps v1)"
    if path.suffix == ".npz":
        fields = read_npz(path, "grasps", FORMAT, (VERSION,), ("hand", "joint_names", "T_table_wrist", "q"))
        with reading(path, fix):
            return validate_grasp_set(_from_npz(fields, where), where)
    obj = read_json(path, "grasps")
    with reading(path, fix):
        return _from_json(obj, where)


def _from_npz(fields: dict, where: str) -> GraspSet:
    target = None
    if "target" in fields:
        target = [t if t else None for t in array_field(fields, "target", "U", (None,), where).tolist()]
    names = array_field(fields, "joint_names", "U", (None,), where)
    return GraspSet(
        scalar(fields, "hand", str, where),
        tuple(str(s) for s in names.tolist()),
        array_field(fields, "T_table_wrist", "iuf", (None, 4, 4), where),
        array_field(fields, "q", "iuf", (None, len(names)), where),
        array_field(fields, "score", "iuf", (None,), where) if "score" in fields else None,
        target,
        array_field(fields, "point", "iuf", (None, 3), where) if "point" in fields else None,
        {k[len("extra.") :]: v for k, v in fields.items() if k.startswith("extra.")},
    )


def save_grasps(g: GraspSet, path: str | Path) -> None:
    """Write atomically; the suffix (``.json`` or ``.npz``) picks the encoding."""
    path = Path(path)
    g = validate_grasp_set(g)
    if path.suffix == ".npz":
        buf = io.BytesIO()
        arrays = {
            "format": np.array(FORMAT),
            "version": np.array(VERSION),
            "hand": np.array(g.hand),
            "joint_names": np.array(g.joint_names),
            "T_table_wrist": g.T_table_wrist,
            "q": g.q,
        }
        if g.score is not None:
            arrays["score"] = g.score
        if g.target is not None:
            arrays["target"] = np.array([t or "" for t in g.target], dtype=str)  # str even when empty
        if g.point is not None:
            arrays["point"] = g.point
        for k, v in g.extras.items():
            arrays[f"extra.{k}"] = v
        np.savez_compressed(buf, **arrays)
        atomic_write_bytes(path, buf.getvalue())
    elif path.suffix == ".json":
        atomic_write_json(path, _to_json(g))
    else:
        raise FormatError(f"{path}: grasp files end in .json or .npz")
