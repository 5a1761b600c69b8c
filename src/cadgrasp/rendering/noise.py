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


def add_depth_noise(view: DepthView, seed: int, config: DepthNoiseConfig | None = None) -> DepthView:
    cfg = config or DepthNoiseConfig()
    rng = np.random.default_rng(seed)
    z = view.depth.astype(np.float64)
    valid = z > 0
    noisy = z + rng.normal(size=z.shape) * (cfg.sigma0_m + cfg.sigma2_per_m * z**2)
    pad = np.pad(z, 1, mode="edge")
    jump = np.zeros_like(z, dtype=bool)
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        jump |= np.abs(pad[dy : dy + z.shape[0], dx : dx + z.shape[1]] - z) > cfg.edge_jump_m
    drop = np.where(jump, rng.uniform(size=z.shape) < cfg.edge_dropout, rng.uniform(size=z.shape) < cfg.random_dropout)
    noisy = np.round(noisy / cfg.quantum_m) * cfg.quantum_m
    noisy[~valid | drop] = 0.0
    return replace(view, depth=noisy.astype(np.float32), noise=True)
