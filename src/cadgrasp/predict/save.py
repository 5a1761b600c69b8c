"""``save_prediction``: a prediction's files in one folder.

* ``grasps.json``: the project's grasp format (``cadgrasp.grasps`` v1, ``cadgrasp.formats.load_grasps``
  reads it), table-frame poses; the camera-frame pose, pre-grasp and squeeze joints, energy, seed and object
  label are extras columns (``Prediction.grasp_set``, read back with ``prediction_columns``);
* ``report.json``: the configuration, the device, the stage-1 models (path, sha256, training steps), the
  table plane, the timings (per call and per returned grasp, beside the paper's runtime table) and every
  grasp (score, energy, object, poses, joints by name);
* ``prediction.png`` and ``prediction.html``: the observed cloud coloured per object (or by height), the hand
  drawn as its cover at the grasp and its predicted IBS (``cadgrasp.ibs.viewer``): the PNG the best grasp, the
  HTML one grasp at a time with a selector and layer switches (self-contained, works offline);
* ``overlay.png`` (with a colour image): the hands drawn over it.
"""

import os
from pathlib import Path
from typing import Any

import numpy as np

from cadgrasp.atomic import atomic_write_json
from cadgrasp.configs import config_to_dict
from cadgrasp.errors import InputError
from cadgrasp.formats.grasps import save_grasps
from cadgrasp.ibs.viewer import render_viewer, render_viewer_png
from cadgrasp.machine import device_info as machine_info
from cadgrasp.predict.config import PredictConfig
from cadgrasp.predict.pictures import render_overlay, viewer_layers
from cadgrasp.predict.prediction import PAPER_SECONDS_PER_GRASP, Prediction
from cadgrasp.structures import Observation
from cadgrasp.version import __version__

REPORT_FORMAT = "cadgrasp.predict_report"
REPORT_VERSION = 1


def device_info(device: str = "cpu") -> dict:
    """The machine a prediction ran on (:func:`cadgrasp.machine.device_info`), the package version and the load."""
    info = machine_info(device) | {"cadgrasp": __version__}
    if hasattr(os, "getloadavg"):  # timings on a shared machine mean little without it
        info["load_average_1min"] = round(os.getloadavg()[0], 2)
    return info


def runtime_table(pred: Prediction) -> dict[str, Any]:
    """Seconds per returned grasp grouped as the paper's runtime table (wrist pose estimation = scene
    network + wrist sampling), beside the paper's figures (RTX 4090, another benchmark)."""
    t = pred.timings
    ours = {
        "wrist_pose_estimation": t.get("scene_network", 0.0) + t.get("wrist_sampling", 0.0),
        "ibs_generation": t.get("ibs_generation", 0.0),
        "ibs_ranking": t.get("ibs_ranking", 0.0),
        "optimization": t.get("optimization", 0.0),
        "total": t.get("total", 0.0),
    }
    n = len(pred)
    return {
        "grasps": n,
        "seconds_per_call": ours,
        "seconds_per_grasp": {k: v / n for k, v in ours.items()} if n else None,
        "paper_seconds_per_grasp": PAPER_SECONDS_PER_GRASP,
        "paper_note": "the paper's runtime table: one RTX 4090, mean of 50 runs, GraspNet-1Billion scenes",
    }


def save_prediction(
    pred: Prediction,
    out_dir: str | Path,
    observation: Observation,
    *,
    config: PredictConfig | None = None,
    models: dict[str, dict] | None = None,
    table: dict | None = None,
    color: np.ndarray | None = None,
    K: np.ndarray | None = None,
    title: str = "",
    extra: dict | None = None,
) -> dict[str, Path]:
    """Write ``pred``'s files (see the module docstring) to ``out_dir``; returns {what: path}.

    ``observation`` is the one ``pred`` was made from (its cloud is drawn); ``config`` and ``models`` (the
    ``CADGrasp``'s) go into the report, with ``table`` (how the table plane was found) and ``extra`` (any
    JSON the caller adds). ``color`` (H, W, 3) uint8 with ``K`` (3, 3) [px] adds ``overlay.png`` (needs the
    observation's camera pose)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {"grasps": out / "grasps.json"}
    save_grasps(pred.grasp_set(), files["grasps"])
    title = title or f"{len(pred)} {pred.hand} grasps predicted by CADGrasp ({pred.source or 'observation'})"
    scene, colours, grasps, centre = viewer_layers(pred, observation.points_table, observation.labels)
    best = f"{title}; the best grasp" if len(pred) else title
    files["png"] = render_viewer_png(scene, colours, grasps[0] if grasps else None, out / "prediction.png", title=best)
    files["html"] = render_viewer(scene, colours, grasps, out / "prediction.html", title=title)
    if color is not None:
        if K is None or observation.T_table_camera is None:
            raise InputError("save_prediction: a colour overlay needs K and the observation's camera pose; pass K=")
        files["overlay"] = render_overlay(color, K, observation.T_table_camera, pred, out / "overlay.png", title)
    report = {
        "format": REPORT_FORMAT,
        "version": REPORT_VERSION,
        "cadgrasp_version": __version__,
        "config": None if config is None else config_to_dict(config),
        "device": device_info(config.device if config is not None else "cpu"),
        "models": models or {},
        "observation": {
            "source": observation.source,
            "n_points": len(observation),
            "has_camera_pose": observation.T_table_camera is not None,
            "labelled": observation.labels is not None,
        },
        "table": table,
        "timings_s": dict(pred.timings),
        "runtime": runtime_table(pred),
        "n_candidates": pred.n_candidates,
        "n_valid": pred.n_valid,
        "grasps": pred.to_dict()["grasps"],
        "pictures_centre_table_m": np.round(centre, 6).tolist(),
        "files": {k: p.name for k, p in files.items()} | {"report": "report.json"},
        "extra": extra or {},
    }
    files["report"] = out / "report.json"
    atomic_write_json(files["report"], report)
    return files
