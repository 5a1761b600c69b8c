"""A picture of a scene a person can look at: colour image, depth and the observed point cloud."""

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from cadgrasp.rendering.camera import CameraIntrinsics, look_at
from cadgrasp.rendering.pointcloud import CloudConfig, view_to_observation
from cadgrasp.rendering.renderer import PALETTE, SceneRenderer
from cadgrasp.structures import Observation, Scene


def _depth_image(depth: np.ndarray) -> np.ndarray:
    valid = depth > 0
    out = np.zeros(depth.shape + (3,), dtype=np.uint8)
    if valid.any():
        lo, hi = np.percentile(depth[valid], [1, 99])
        t = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
        # near = warm, far = cool
        out[..., 0] = (255 * (1 - t)).astype(np.uint8)
        out[..., 1] = (255 * (1 - np.abs(t - 0.5) * 2) * 0.8).astype(np.uint8)
        out[..., 2] = (255 * t).astype(np.uint8)
        out[~valid] = 0
    return out


def cloud_image(obs: Observation, T_table_eye: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """Splat the cloud into a virtual camera (z-buffered 2x2 points), coloured by label."""
    T = np.linalg.inv(T_table_eye)
    p = obs.points_table @ T[:3, :3].T + T[:3, 3]
    keep = p[:, 2] > 0.05
    p = p[keep]
    labels = obs.labels[keep] if obs.labels is not None else np.zeros(len(p), dtype=np.int16)
    u = np.round(intr.fx * p[:, 0] / p[:, 2] + intr.cx).astype(int)
    v = np.round(intr.fy * p[:, 1] / p[:, 2] + intr.cy).astype(int)
    img = np.full((intr.height, intr.width, 3), 255, dtype=np.uint8)
    zbuf = np.full((intr.height, intr.width), np.inf)
    col = np.where(labels[:, None] > 0, (PALETTE[(labels - 1) % len(PALETTE)] * 255), 150).astype(np.uint8)
    order = np.argsort(-p[:, 2])  # far first, near overwrite
    for du in (0, 1):
        for dv in (0, 1):
            uu, vv = u[order] + du, v[order] + dv
            ok = (uu >= 0) & (uu < intr.width) & (vv >= 0) & (vv < intr.height)
            img[vv[ok], uu[ok]] = col[order][ok]
            zbuf[vv[ok], uu[ok]] = np.minimum(zbuf[vv[ok], uu[ok]], p[order][ok, 2])
    return img


def scene_picture(
    scene: Scene, T_table_camera: np.ndarray, out: str | Path, size: tuple[int, int] = (480, 360), backend: str = "auto"
) -> Path:
    """Write a PNG with three panels: colour view, depth, and the point cloud seen from above-side."""
    intr = CameraIntrinsics().resized(*size)
    r = SceneRenderer(scene, intr, backend=backend)
    view = r.render(T_table_camera)
    rgb = r.render_rgb(T_table_camera)
    r.close()
    obs = view_to_observation(view, CloudConfig(n_points=120_000))
    centre = obs.points_table[obs.labels > 0].mean(0) if obs.labels is not None and (obs.labels > 0).any() else 0
    eye_dir = np.array([-T_table_camera[0, 3], -T_table_camera[1, 3], 0.0])
    eye_dir = eye_dir / (np.linalg.norm(eye_dir) + 1e-9) * 0.5 + np.array([0, 0, 0.45])
    cloud = cloud_image(obs, look_at(np.asarray(centre) + eye_dir, centre), intr)
    panels = [p for p in (rgb, _depth_image(view.depth), cloud) if p is not None]
    titles = (["colour (MuJoCo GL)"] if rgb is not None else []) + ["depth", "point cloud (other viewpoint)"]
    W, H = size
    canvas = Image.new("RGB", (W * len(panels), H + 24), "white")
    draw = ImageDraw.Draw(canvas)
    for i, (p, t) in enumerate(zip(panels, titles)):
        canvas.paste(Image.fromarray(p), (i * W, 24))
        draw.text((i * W + 6, 6), t, fill=(0, 0, 0))
    draw.text((W * len(panels) - 230, 6), f"{scene.name}: {len(scene.objects)} objects", fill=(0, 0, 0))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(out)
    return out
