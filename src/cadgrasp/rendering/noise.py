"""Optional depth-sensor noise (off by default; labels are made from clean depth).

Model, per pixel with depth z [m]:
* axial Gaussian noise with sigma(z) = ``sigma0_m`` + ``sigma2_per_m`` * z^2 (0.5 mm + 2 mm/m^2:
  about 1.5 mm at 0.7 m, the order of a RealSense D435 at short range);
* pixels on depth edges (a 4-neighbour differs by more than ``edge_jump_m``) are dropped with
  probability ``edge_dropout``, other pixels with ``random_dropout``;
* quantization to ``quantum_m`` (1 mm, like a 16-bit depth PNG with depth scale 0.001).
"""

from dataclasses import dataclass, replace

import numpy as np

from cadgrasp.structures import DepthView


@dataclass(frozen=True)
class DepthNoiseConfig:
    sigma0_m: float = 0.0005
    sigma2_per_m: float = 0.002
    edge_jump_m: float = 0.02
    edge_dropout: float = 0.5
    random_dropout: float = 0.005
    quantum_m: float = 0.001


def _four_neighbours(z: np.ndarray) -> list[np.ndarray]:
    """The depth (H, W) of each pixel's upper, lower, left and right neighbour (the image edge repeated)."""
    H, W = z.shape
    pad = np.pad(z, 1, mode="edge")
    return [pad[dy : dy + H, dx : dx + W] for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2))]


def add_depth_noise(view: DepthView, seed: int, config: DepthNoiseConfig | None = None) -> DepthView:
    cfg = config or DepthNoiseConfig()
    rng = np.random.default_rng(seed)
    z = view.depth.astype(np.float64)
    valid = z > 0
    noisy = z + rng.normal(size=z.shape) * (cfg.sigma0_m + cfg.sigma2_per_m * z**2)
    jump = np.any([np.abs(n - z) > cfg.edge_jump_m for n in _four_neighbours(z)], axis=0)
    drop = np.where(jump, rng.uniform(size=z.shape) < cfg.edge_dropout, rng.uniform(size=z.shape) < cfg.random_dropout)
    noisy = np.round(noisy / cfg.quantum_m) * cfg.quantum_m
    noisy[~valid | drop] = 0.0
    return replace(view, depth=noisy.astype(np.float32), noise=True)


@dataclass(frozen=True)
class StereoNoiseConfig:
    """An active-stereo RGB-D camera (Intel RealSense D4xx-like), for training views that look like a real sensor's.

    Depth is measured as the disparity d = f b / z [px] between two imagers ``baseline_m`` apart along the camera's x
    axis (f the focal length [px]), so its noise and quantization grow with z^2. What such a camera gets wrong, in
    the order it is applied:

    * **stereo shadows**: a surface point the second imager cannot see behind a nearer one has no depth (the band on
      the left of every foreground edge, as wide as the disparity jump);
    * **thin parts** (narrower than ``thin_px`` pixels in the image) return nothing with probability ``thin_dropout``;
    * **dark or specular parts**: each object is, with probability ``dark_object``, missing a smooth random patch of
      about ``dark_fraction`` of its pixels;
    * **flying pixels**: a pixel on a depth edge (a jump over ``edge_jump_m``, 3 % of the depth and 4 pixel
      footprints) takes, with probability ``flying``, a depth between the two sides; another ``edge_dropout`` of the
      edge pixels is missing;
    * **noise**: Gaussian disparity noise ``sigma_disparity_px`` (sub-pixel matching) plus a smooth depth wobble
      ``wobble_m``, then **quantization** to ``subpixel`` of a pixel of disparity;
    * ``random_dropout`` of all pixels is missing.

    Thin and dark parts need the view's segmentation (rendered views); without it those two steps are skipped.
    """

    baseline_m: float = 0.05
    sigma_disparity_px: float = 0.08
    subpixel: float = 1.0 / 8.0
    wobble_m: float = 0.0007
    edge_jump_m: float = 0.015
    flying: float = 0.3
    edge_dropout: float = 0.3
    thin_px: int = 3
    thin_dropout: float = 0.7
    dark_object: float = 0.15
    dark_fraction: float = 0.4
    random_dropout: float = 0.002
    min_depth_m: float = 0.2
    """Nearer than this the camera returns nothing (a D435's minimum range is about 0.2 m at 640 x 480)."""
    max_depth_m: float = 3.0
    """Farther than this it returns nothing either (the projector's pattern fades)."""


def _stereo_shadow(disparity: np.ndarray, max_shift: int) -> np.ndarray:
    """(H, W) bool: pixels whose surface the second imager (to the camera's right) cannot see: some pixel s to the
    right has a disparity larger by at least s (a nearer surface maps over it)."""
    H, W = disparity.shape
    shadow = np.zeros((H, W), bool)
    for s in range(1, min(max_shift, W - 1) + 1):
        shadow[:, : W - s] |= disparity[:, s:] - disparity[:, : W - s] >= s
    return shadow


def _smooth_field(shape: tuple[int, int], rng: np.random.Generator, cell_px: int) -> np.ndarray:
    """A smooth random field in [0, 1) of ``shape``: uniform noise on a coarse grid, bilinearly upsampled."""
    from scipy.ndimage import zoom

    H, W = shape
    coarse = rng.uniform(size=(H // cell_px + 2, W // cell_px + 2))
    f = zoom(coarse, cell_px, order=1)
    return f[:H, :W]


def add_stereo_noise(view: DepthView, seed: int, config: StereoNoiseConfig | None = None) -> DepthView:
    """The view as an active-stereo camera would see it (:class:`StereoNoiseConfig`); deterministic in ``seed``."""
    from scipy.ndimage import binary_opening

    cfg = config or StereoNoiseConfig()
    rng = np.random.default_rng(seed)
    z = view.depth.astype(np.float64)
    fb = float(view.K[0, 0]) * cfg.baseline_m  # [px m]
    valid = z > 0
    disparity = np.where(valid, fb / np.where(valid, z, 1.0), 0.0)
    drop = _stereo_shadow(disparity, int(np.ceil(disparity.max())) if valid.any() else 0) & valid
    seg = view.segmentation
    if seg is not None:
        k = 2 * (cfg.thin_px // 2) + 1
        for label in np.unique(seg[seg > 0]):
            part = seg == label
            thin = part & ~binary_opening(part, np.ones((k, k), bool))
            drop |= thin & (rng.uniform(size=z.shape) < cfg.thin_dropout)
            if rng.uniform() < cfg.dark_object:
                drop |= part & (_smooth_field(z.shape, rng, 24) < cfg.dark_fraction)
    neighbours = _four_neighbours(z)
    far = np.max(neighbours, axis=0)
    near = np.min(np.where(np.stack(neighbours) > 0, neighbours, np.inf), axis=0)
    # a discontinuity, not a steep surface: the jump exceeds edge_jump_m and 4 pixel footprints (z / f each)
    jump = np.maximum(np.maximum(cfg.edge_jump_m, 4.0 * z / float(view.K[0, 0])), 0.03 * z)
    edge = valid & ((far - z > jump) | (z - near > jump))
    fly = edge & (rng.uniform(size=z.shape) < cfg.flying)
    lo, hi = np.minimum(z, np.where(np.isfinite(near), near, z)), np.maximum(z, far)
    out = np.where(fly, lo + rng.uniform(size=z.shape) * (hi - lo), z)
    drop |= edge & ~fly & (rng.uniform(size=z.shape) < cfg.edge_dropout)
    d = np.where(valid, fb / np.where(out > 0, out, 1.0), 0.0) + rng.normal(size=z.shape) * cfg.sigma_disparity_px
    d = np.round(d / cfg.subpixel) * cfg.subpixel
    ok = valid & (d > 0)
    out = np.where(ok, fb / np.where(ok, d, 1.0), 0.0) + (_smooth_field(z.shape, rng, 40) - 0.5) * 2 * cfg.wobble_m
    drop |= rng.uniform(size=z.shape) < cfg.random_dropout
    out[~ok | drop | (out < cfg.min_depth_m) | (out > cfg.max_depth_m)] = 0.0
    return replace(view, depth=out.astype(np.float32), noise=True)
