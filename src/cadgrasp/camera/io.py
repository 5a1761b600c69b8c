"""Reading a real user's files: depth image, point cloud, mask and colour image.

Depth: a 16-bit single-channel PNG (integer units x ``depth_scale``) or a ``.npy`` (H, W) array (float: metres,
``depth_scale`` ignored; integer: units x ``depth_scale``). 0, negative, NaN and infinite pixels mean "no
measurement" and come back as 0 (the ``DepthView`` convention). Point clouds: ``.ply`` (vertex x, y, z) or
``.npy`` (N, 3), in metres.
"""

from pathlib import Path

import numpy as np

from cadgrasp.camera.ply import read_ply_points
from cadgrasp.errors import FormatError, InputError
from cadgrasp.units import MAX_CAMERA_DISTANCE_M, millimetres_message

MAX_MEDIAN_DEPTH_M = MAX_CAMERA_DISTANCE_M
"""A median depth beyond this is taken as a unit error (millimetres read as metres)."""
MIN_MEDIAN_DEPTH_M = 0.02
"""A median depth below this is taken as a unit error (metres scaled by 0.001 again)."""
DEPTH_SUFFIXES = (".png", ".npy")
CLOUD_SUFFIXES = (".ply", ".npy")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def _existing(path: str | Path, what: str, suffixes: tuple[str, ...]) -> Path:
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise InputError(
            f"{what} {path}: unknown file extension {path.suffix or '(none)'!r}; use one of {', '.join(suffixes)}"
        )
    if not path.is_file():
        raise InputError(f"{what} {path} does not exist")
    return path


def _open_image(path: Path, what: str):
    from PIL import Image, UnidentifiedImageError

    try:
        img = Image.open(path)
        img.load()
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise FormatError(f"{what} {path} cannot be read as an image ({exc}); is it corrupt or truncated?") from exc
    return img


def _load_npy(path: Path, what: str) -> np.ndarray:
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise FormatError(f"{what} {path} cannot be read as a .npy array ({exc}); is it corrupt?") from exc


def load_depth(path: str | Path, depth_scale: float) -> np.ndarray:
    """(H, W) float32 depth [m] along the optical axis (camera z), 0 where there is no measurement."""
    path = _existing(path, "depth image", DEPTH_SUFFIXES)
    if not (isinstance(depth_scale, (int, float)) and 0 < depth_scale <= 1):
        raise InputError(f"depth_scale = {depth_scale!r} must be metres per unit in (0, 1], e.g. 0.001 for millimetres")
    if path.suffix.lower() == ".png":
        img = _open_image(path, "depth image")
        if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
            raise FormatError(
                f"depth image {path} is a {img.mode!r} image, not 16-bit single-channel depth; save the raw depth "
                "(e.g. RealSense z16) as a 16-bit PNG, or as a float .npy in metres"
            )
        raw = np.asarray(img)
        floating = False
    else:
        raw = _load_npy(path, "depth image")
        if raw.ndim == 3 and raw.shape[2] == 1:
            raw = raw[:, :, 0]
        if raw.dtype.kind not in "fiu" or raw.dtype == np.bool_:
            raise FormatError(f"depth image {path} has dtype {raw.dtype}; save float metres or integer depth units")
        floating = raw.dtype.kind == "f"
    if raw.ndim != 2 or min(raw.shape, default=0) < 1:
        raise InputError(f"depth image {path} has shape {raw.shape}; expected one (H, W) image")
    scale = 1.0 if floating else float(depth_scale)
    return check_depth(raw.astype(np.float64) * scale, str(path), floating, depth_scale)


def check_depth(depth: np.ndarray, where: str, floating: bool = True, depth_scale: float = 1.0) -> np.ndarray:
    """Validate an (H, W) depth [m] and return it as float32 with 0 for no measurement."""
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2 or min(d.shape, default=0) < 1:
        raise InputError(f"{where}: depth must be one (H, W) image, got shape {d.shape}")
    valid = np.isfinite(d) & (d > 0)
    if not valid.any():
        raise InputError(
            f"{where}: the depth image has no valid pixel (all 0, negative, NaN or inf); check the file is the "
            "depth stream, not an empty frame"
        )
    med = float(np.median(d[valid]))
    if med > MAX_MEDIAN_DEPTH_M:
        fix = (
            "save float depth in metres (divide by 1000)"
            if floating
            else f"set depth_scale 0.001 in the camera JSON (it is {depth_scale:g})"
        )
        raise InputError(millimetres_message(where, f"median depth {med:.1f} m", fix))
    if med < MIN_MEDIAN_DEPTH_M:
        fix = (
            "save float depth in metres"
            if floating
            else f"check depth_scale in the camera JSON (it is {depth_scale:g})"
        )
        raise InputError(f"{where}: median depth {med * 1000:.2f} mm is too close for a table camera; {fix}")
    return np.where(valid, d, 0.0).astype(np.float32)


def load_cloud(path: str | Path) -> np.ndarray:
    """(N, 3) float32 points [m] of a ``.ply`` (vertex x, y, z) or ``.npy`` (N, 3) file; non-finite points kept
    (:func:`cadgrasp.camera.observation_from_cloud` drops and counts them)."""
    path = _existing(path, "point cloud", CLOUD_SUFFIXES)
    if path.suffix.lower() == ".ply":
        pts = read_ply_points(path)
    else:
        pts = _load_npy(path, "point cloud")
        if pts.dtype.kind not in "fiu":
            raise FormatError(f"point cloud {path} has dtype {pts.dtype}; save an (N, 3) float array in metres")
    if pts.ndim != 2 or pts.shape[1] != 3:
        hint = "; keep x, y, z only (points[:, :3])" if pts.ndim == 2 and pts.shape[1] > 3 else ""
        raise InputError(f"point cloud {path} has shape {pts.shape}; expected (N, 3) points in metres{hint}")
    if len(pts) == 0:
        raise InputError(f"point cloud {path} is empty (0 points); export the cloud again")
    return pts.astype(np.float32)


def load_mask(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool workspace mask (nonzero = keep) from a PNG (any mode; alpha ignored) or a ``.npy``."""
    path = _existing(path, "mask", (".png", ".npy"))
    if path.suffix.lower() == ".npy":
        m = _load_npy(path, "mask")
        if m.ndim == 3 and m.shape[2] == 1:
            m = m[:, :, 0]
    else:
        img = _open_image(path, "mask")
        if img.mode in ("RGBA", "LA", "P", "PA"):
            img = img.convert("RGB")
        m = np.asarray(img)
        if m.ndim == 3:
            m = m.max(2)  # a pixel is kept when any channel is nonzero
    if m.ndim != 2:
        raise InputError(f"mask {path} has shape {m.shape}; expected one (H, W) image")
    if tuple(m.shape) != tuple(shape):
        raise InputError(
            f"mask {path} is {m.shape[1]}x{m.shape[0]} px but the depth image is {shape[1]}x{shape[0]} px; "
            "save the mask at the depth image's resolution"
        )
    keep = m != 0
    if not keep.any():
        raise InputError(f"mask {path} keeps no pixel (all zero); paint the workspace nonzero")
    return keep


def load_color(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB colour image (for pictures only)."""
    path = _existing(path, "colour image", IMAGE_SUFFIXES)
    img = _open_image(path, "colour image")
    if img.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        raise InputError(f"colour image {path} is a {img.mode!r} image (depth?); pass the RGB image")
    return np.asarray(img.convert("RGB"), dtype=np.uint8)
