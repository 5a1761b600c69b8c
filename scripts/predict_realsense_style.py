"""`cadgrasp predict` on a RealSense-style input with intrinsics only, and where the returned hands really are.

usage: python scripts/predict_realsense_style.py [SCENE.json] [--out DIR] [--seed N] [-- PREDICT FLAGS...]

(flags after ``--`` go to `cadgrasp predict`, e.g. ``-- --observed-weight 30``)

1. renders one noisy 640 x 480 view of a test scene (default data/test/random_00001.json) and writes what a
   RealSense D435 gives: a 16-bit depth PNG in millimetres, a colour PNG and a camera JSON with the intrinsics only
   (no table pose);
2. runs `cadgrasp predict --depth --camera --color` on them (the table plane is fitted);
3. maps the grasps from the fitted table frame into the scene's own table frame (the true camera pose is known
   because the view was rendered) and measures, in MuJoCo, each hand's signed distance to the scene at the grasp
   (negative = penetration) and the lift verdict.

docs/predict.md shows the picture and the numbers this printed.
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from cadgrasp.formats import load_grasps
from cadgrasp.formats.scene import load_scene
from cadgrasp.rendering import CameraIntrinsics, SceneRenderer, add_depth_noise, sample_views
from cadgrasp.sim_eval import EvalConfig, Evaluator
from cadgrasp.structures import GraspSet


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", nargs="?", default="data/test/random_00001.json", type=Path)
    ap.add_argument("--out", default=Path("runs/predict_realsense_style"), type=Path)
    ap.add_argument("--seed", default=3, type=int)
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    a = ap.parse_args(argv[: argv.index("--")] if "--" in argv else argv)
    a.out.mkdir(parents=True, exist_ok=True)
    scene = load_scene(a.scene)
    K = CameraIntrinsics()
    renderer = SceneRenderer(scene, K)
    T_table_camera = sample_views(1, seed=a.seed)[0]
    view = add_depth_noise(renderer.render(T_table_camera), seed=a.seed)
    depth_png, color_png, camera = a.out / "depth.png", a.out / "color.png", a.out / "camera.json"
    Image.fromarray(np.round(view.depth * 1000).astype(np.uint16)).save(depth_png)
    rgb = renderer.render_rgb(T_table_camera)
    cmd = [sys.executable, "-m", "cadgrasp", "predict", "--depth", str(depth_png), "--camera", str(camera)]
    if rgb is not None:
        Image.fromarray(rgb).save(color_png)
        cmd += ["--color", str(color_png)]
    camera.write_text(json.dumps({"K": K.K.tolist(), "depth_scale": 0.001}, indent=2))
    pred = a.out / "prediction"
    cmd += ["--out", str(pred), *extra]
    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)

    T_fit = np.array(json.loads((pred / "report.json").read_text())["table"]["T_table_camera"])
    T_scene_fit = T_table_camera @ np.linalg.inv(T_fit)  # fitted table frame -> the scene's table frame
    tilt = np.degrees(np.arccos(np.clip(T_scene_fit[2, 2], -1.0, 1.0)))
    print(f"fitted table vs the true one: {tilt:.3f} deg tilt, {1000 * T_scene_fit[2, 3]:.2f} mm height offset")
    g = load_grasps(pred / "grasps.json")
    if not len(g):
        print("no grasp returned")
        return
    gs = GraspSet(g.hand, g.joint_names, T_scene_fit @ g.T_table_wrist, g.q, g.score, None, None)
    ev = Evaluator(scene, g.hand, EvalConfig(mode="protocol"))
    records = ev.evaluate(gs).records
    low = lowest_hand_points(gs)
    for i, r in enumerate(records):
        d_mm = 1000 * ev.clearance(gs.T_table_wrist[i], gs.q[i], 0.05)
        verdict = "success" if r.success else f"fail ({r.reason})"
        z = gs.T_table_wrist[i, 2, 3]
        print(
            f"grasp {i}: hand-scene signed distance {d_mm:+.1f} mm at the grasp, lowest hand surface point "
            f"{1000 * low[i]:+.1f} mm above the table top, wrist {z:.3f} m up; {verdict}"
        )


def lowest_hand_points(gs: GraspSet) -> np.ndarray:
    """(G,) height [m] of each hand's lowest collision-surface sample above the table top (negative: in it)."""
    import torch

    from cadgrasp.kinematics import HandModel, sample_hand_point_sets, transform_link_points

    hand = HandModel(gs.hand, dtype=torch.float64)
    ps = sample_hand_point_sets(hand)
    poses = hand.forward_kinematics(torch.as_tensor(gs.q), torch.as_tensor(gs.T_table_wrist))
    return transform_link_points(poses, ps.surface_points, ps.surface_link)[..., 2].min(-1).values.numpy()


if __name__ == "__main__":
    main()
