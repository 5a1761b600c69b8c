"""``cadgrasp predict``: grasps for one depth image (or point cloud) of a table, from the learned pipeline.

Inputs: ``--depth D.png|D.npy --camera C.json`` (16-bit PNG in depth units, or .npy; the camera JSON holds
``K``, ``depth_scale`` and optionally ``T_table_camera``) or ``--cloud P.ply|P.npy`` (metres; ``--cloud-frame
camera|table``, with ``--camera`` for its intrinsics / pose when known). Without a table pose the table plane
is fitted (RANSAC) and reported. ``--mask M.png`` keeps only the masked pixels; ``--color RGB.png`` adds an
overlay picture. Writes to ``--out``: ``grasps.json`` (project format, table frame; camera-frame pose,
pre-grasp and squeeze joints as extras), ``report.json`` (config, device, model checksums, timings,
grasps), ``prediction.png`` and ``prediction.html`` (cloud, hands, predicted IBS). See docs/predict.md.
"""

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from cadgrasp.cli._common import add_json_flag, print_json
from cadgrasp.cli._config_args import add_config_arguments, config_from_args
from cadgrasp.cli._stage2_args import add_stage2_arguments, optimizer_from_args
from cadgrasp.errors import CadGraspError, InputError
from cadgrasp.pipeline import PipelineConfig
from cadgrasp.predict import DEFAULT_WEIGHTS_NOTE, PredictConfig
from cadgrasp.stage1.learned import LearnedStage1Config

STAGE1_FLAGS = [
    "n_seeds",
    "wrist_top_k",
    "wrist_sampler",
    "wrist_steps",
    "ibs_sampler",
    "ibs_steps",
    "ibs_occupancy_budget",
]
"""Stage-1 settings the command takes as flags (the rest keep their defaults)."""


@dataclass(frozen=True)
class PredictInputs:
    """The files ``cadgrasp predict`` reads and the folder it writes."""

    depth: Path | None = None
    """Depth image: 16-bit PNG (units x the camera JSON's depth_scale) or .npy (float metres); needs --camera."""
    camera: Path | None = None
    """Camera JSON: K (or fx, fy, cx, cy), depth_scale, optional width/height and T_table_camera."""
    cloud: Path | None = None
    """Point cloud instead of a depth image: .ply (vertex x, y, z) or .npy (N, 3), metres."""
    cloud_frame: Literal["camera", "table"] = "camera"
    """Frame of --cloud: camera (OpenCV: x right, y down, z forward) or table (z up, table top z = 0)."""
    mask: Path | None = None
    """Workspace / object mask PNG at the depth image's size: nonzero pixels are kept (--depth only)."""
    color: Path | None = None
    """Colour image registered to the depth image, for an overlay picture (pictures only)."""
    out: Path = Path("cadgrasp_predict")
    """Folder for grasps.json, report.json and the pictures."""
    scene_weights: str = "default"
    """Scene network: a `cadgrasp train scene` run folder, or default (the shipped weights)."""
    wrist_weights: str = "default"
    """Wrist-pose diffusion: a `cadgrasp train wrist` run folder, or default."""
    ibs_weights: str = "default"
    """IBS diffusion: a `cadgrasp train ibs` run folder, or default."""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "predict", help="grasps for one depth image or point cloud of a table (learned pipeline)", description=__doc__
    )
    add_config_arguments(p, PredictInputs, group="inputs and outputs")
    add_config_arguments(p, PredictConfig, include=["hand", "top", "device", "seed", "threads"])
    add_config_arguments(p, LearnedStage1Config, include=STAGE1_FLAGS, group="stage 1")
    add_stage2_arguments(p, group="stage 2")
    add_config_arguments(p, PipelineConfig, include=["ibs_rounds"], group="stage 1")
    add_config_arguments(
        p, PipelineConfig, include=["critic", "critic_particles", "critic_candidates", "critic_retry_below"],
        group="grasp critic",
    )  # fmt: skip
    add_json_flag(p)
    p.set_defaults(func=run)


def config_from(args: argparse.Namespace) -> PredictConfig:
    """The ``PredictConfig`` the flags describe (defaults from the dataclasses)."""
    pipeline = config_from_args(PipelineConfig, args, optimizer=optimizer_from_args(args))
    stage1 = config_from_args(LearnedStage1Config, args)
    return config_from_args(PredictConfig, args, stage1=stage1, pipeline=pipeline)


def check_inputs(inp: PredictInputs) -> None:
    """One clear error for a wrong combination of input flags (before any file is read or model loaded)."""
    if inp.depth is not None and inp.cloud is not None:
        raise InputError("give either --depth (with --camera) or --cloud, not both")
    if inp.depth is None and inp.cloud is None:
        raise InputError("no input: give --depth D.png --camera C.json, or --cloud P.ply|P.npy")
    if inp.depth is not None and inp.camera is None:
        raise InputError("--depth needs --camera C.json (K, depth_scale, optional T_table_camera); see docs/predict.md")
    if inp.mask is not None and inp.depth is None:
        raise InputError("--mask applies to a depth image (--depth); crop the cloud itself for --cloud")
    for flag in ("depth", "camera", "cloud", "mask", "color"):
        path = getattr(inp, flag)
        if path is not None and not Path(path).is_file():
            raise InputError(f"--{flag.replace('_', '-')} {path}: no such file; check the path")


def read_camera_input(inp: PredictInputs, seed: int = 0):
    """The ``CameraInput`` (observation, view, table plane, colour) of the input flags."""
    from cadgrasp.camera import (
        PlaneFitConfig,
        load_camera_json,
        load_cloud,
        load_color,
        load_depth,
        load_mask,
        observation_from_cloud,
        observation_from_depth,
    )

    plane = PlaneFitConfig(seed=seed)
    camera = None if inp.camera is None else load_camera_json(inp.camera)
    if inp.depth is not None:
        depth = load_depth(inp.depth, camera.depth_scale)
        mask = None if inp.mask is None else load_mask(inp.mask, depth.shape)
        color = None if inp.color is None else load_color(inp.color)
        ci = observation_from_depth(depth, camera, mask=mask, plane=plane, color=color, source=Path(inp.depth).name)
    else:
        points = load_cloud(inp.cloud)
        size = None if camera is None or camera.width is None else (camera.width, camera.height)
        ci = observation_from_cloud(
            points,
            frame=inp.cloud_frame,
            T_table_camera=None if camera is None else camera.T_table_camera,
            K=None if camera is None else camera.K,
            image_size=size,
            plane=plane,
            source=Path(inp.cloud).name,
        )
        if inp.color is not None:
            color = load_color(inp.color)
            if color.shape[:2] != ci.image_hw:
                raise InputError(
                    f"--color {inp.color} is {color.shape[1]}x{color.shape[0]} px but the cloud's image grid is "
                    f"{ci.image_hw[1]}x{ci.image_hw[0]} px; pass --camera with the colour stream's intrinsics"
                )
            ci = dataclasses.replace(ci, color=color)
    if ci.observation.image_hw is None:  # the range-image scene network needs the pixel grid's size
        ci = dataclasses.replace(ci, observation=dataclasses.replace(ci.observation, image_hw=ci.image_hw))
    return ci


def table_line(table) -> str:
    """One line on how the table plane was found."""
    if table.source == "given":
        return f"table plane: given (T_table_camera), camera {table.camera_height_m:.3f} m above it"
    n = ", ".join(f"{x:+.3f}" for x in table.normal_camera)
    return (
        f"table plane: fitted, normal ({n}) in the camera frame, inlier fraction {table.inlier_fraction:.2f} "
        f"({table.n_inliers} points), rms {table.rms_m * 1000:.1f} mm, camera {table.camera_height_m:.3f} m above it"
    )


TIMING_NAMES = {
    "scene_network": "scene network",
    "wrist_sampling": "wrist sampling",
    "ibs_generation": "IBS generation",
    "ibs_ranking": "IBS ranking",
    "optimization": "optimization",
}


def timing_line(pred) -> str:
    """Seconds per stage, the total and the total per returned grasp, beside the paper's."""
    t = pred.timings
    parts = ", ".join(f"{name} {t[k]:.2f} s" for k, name in TIMING_NAMES.items())
    per = f"; {t['total'] / len(pred):.2f} s per grasp" if len(pred) else ""
    return f"timings: {parts}; total {t['total']:.2f} s{per} (the paper: 6.51 s per grasp on an RTX 4090)"


def grasp_line(pred, i: int) -> str:
    p = pred.point[i]
    obj = pred.target[i] or (f"label {pred.object_label[i]}" if pred.object_label[i] >= 0 else "-")
    where = "camera" if pred.T_camera_wrist is not None else "table"
    w = (pred.T_camera_wrist if pred.T_camera_wrist is not None else pred.T_table_wrist)[i, :3, 3]
    return (
        f"  grasp {i}: score {pred.score[i]:+.3f} (energy {pred.energy[i]:.3f}), IBS Q {pred.fc_score[i]:.2f}, "
        + ("" if pred.success_probability is None else f"P(success) {pred.success_probability[i]:.2f}, ")
        + f"object {obj}, grasp point ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m table, wrist "
        f"({w[0]:+.3f}, {w[1]:+.3f}, {w[2]:+.3f}) m {where}, seed {pred.seed_index[i]}"
    )


def weights_line(models: dict) -> str:
    if all(m["default"] for m in models.values()):
        return DEFAULT_WEIGHTS_NOTE
    return "weights: " + ", ".join(f"{k} {m['path']} (sha256 {m['sha256'][:12]})" for k, m in models.items())


def run(args: argparse.Namespace) -> int:
    from cadgrasp.predict import CADGrasp, save_prediction

    inp = config_from_args(PredictInputs, args)
    cfg = config_from(args)
    check_inputs(inp)
    ci = read_camera_input(inp, cfg.seed)
    weights = {"scene": inp.scene_weights, "wrist": inp.wrist_weights, "ibs": inp.ibs_weights}
    try:
        model = CADGrasp.from_pretrained(weights, config=cfg)
    except CadGraspError as exc:
        raise InputError(f"cannot load the stage-1 models: {exc}") from None
    pred = model(ci.observation)
    files = save_prediction(
        pred,
        inp.out,
        ci.observation,
        config=cfg,
        models=model.models,
        table=ci.table.summary(),
        color=ci.color,
        K=ci.K,
        extra={"input": ci.summary(), "weights_note": weights_line(model.models)},
    )
    if args.json:
        d = pred.to_dict()
        print_json(
            {
                "input": ci.summary(),
                "table": ci.table.summary(),
                "weights": model.models,
                "weights_note": weights_line(model.models),
                "hand": cfg.hand,
                "n_grasps": len(pred),
                "n_candidates": pred.n_candidates,
                "n_valid": pred.n_valid,
                "grasps": d["grasps"],
                "timings_s": d["timings_s"],
                "seconds_per_grasp": d["seconds_per_grasp"],
                "files": {k: str(v) for k, v in files.items()},
            }
        )
        return 0
    kept = ci.counts.get("kept", len(ci.observation))
    used = kept if cfg.max_points is None else min(kept, cfg.max_points)
    print(
        f"cadgrasp predict: {ci.observation.source}, {ci.image_hw[1]}x{ci.image_hw[0]} px, {kept} points kept "
        f"({used} used)"
    )
    print(table_line(ci.table))
    print(weights_line(model.models))
    if not len(pred):
        print(
            f"no grasp: none of the {pred.n_candidates} IBS candidates passed the force-closure filter "
            "(try another --seed or more --wrist-top-k)"
        )
    else:
        print(f"{len(pred)} {cfg.hand} grasps ({pred.n_valid} of {pred.n_candidates} IBS candidates kept), best first:")
        for i in range(len(pred)):
            print(grasp_line(pred, i))
    print(timing_line(pred))
    print("wrote " + ", ".join(str(v) for v in files.values()))
    return 0
