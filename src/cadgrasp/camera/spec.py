"""The camera JSON of ``cadgrasp predict``: intrinsics, depth unit and (optionally) the table pose.

Schema (one JSON object; every length in metres, pixels for the intrinsics)::

    {
      "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],   # or the four keys "fx", "fy", "cx", "cy" [px]
      "width": 640, "height": 480,                  # [px]; optional when a depth image gives them
      "depth_scale": 0.001,                         # metres per depth unit (RealSense 16-bit PNG: 0.001);
                                                    #   optional, default 0.001; ignored for float .npy depth
      "T_table_camera": [[...4 x 4...]],            # optional: camera pose in the table frame (OpenCV axes:
                                                    #   x right, y down, z forward; table top z = 0, z up);
                                                    #   null or absent: the table plane is fitted
      "meta": {...}                                 # optional, free-form, ignored
    }

Unknown keys are refused (a typo such as ``depth-scale`` would otherwise be silently ignored).
"""

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadgrasp.errors import FormatError, InputError
from cadgrasp.geometry.rotations import check_rigid
from cadgrasp.rendering.camera import CameraIntrinsics
from cadgrasp.units import MAX_CAMERA_DISTANCE_M

KNOWN_KEYS = ("K", "fx", "fy", "cx", "cy", "width", "height", "depth_scale", "T_table_camera", "meta", "format")
DEFAULT_DEPTH_SCALE = 0.001
"""[m per unit]: millimetres, the unit of RealSense, Kinect and most 16-bit depth PNGs."""
MAX_POSE_TRANSLATION_M = MAX_CAMERA_DISTANCE_M
"""A camera farther than this from the table origin is taken as a pose written in millimetres."""


@dataclass
class CameraSpec:
    """A pinhole depth camera: intrinsics, image size, depth unit and, when known, its pose over the table."""

    K: np.ndarray
    """(3, 3) pinhole intrinsics [px] (no skew)."""
    width: int | None = None
    """Image width [px]; None until a depth image gives it."""
    height: int | None = None
    """Image height [px]; None until a depth image gives it."""
    depth_scale: float = DEFAULT_DEPTH_SCALE
    """Metres per depth unit of integer depth images (0.001 for a PNG in millimetres)."""
    T_table_camera: np.ndarray | None = None
    """(4, 4) camera pose in the table frame (OpenCV axes), or None: the table plane is fitted."""

    def __post_init__(self) -> None:
        self.K = check_intrinsics(self.K, "CameraSpec.K")
        for name in ("width", "height"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
                raise InputError(f"camera {name} = {v!r} is invalid: it must be a whole number of pixels >= 1")
        if not (isinstance(self.depth_scale, (int, float)) and 0 < self.depth_scale <= 1):
            raise InputError(
                f"camera depth_scale = {self.depth_scale!r} is invalid: it is metres per depth unit in (0, 1], "
                "e.g. 0.001 for a 16-bit PNG in millimetres"
            )
        self.depth_scale = float(self.depth_scale)
        if self.T_table_camera is not None:
            self.T_table_camera = check_pose(self.T_table_camera, "camera T_table_camera")

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The rendering module's camera model (needs the image size)."""
        if self.width is None or self.height is None:
            raise InputError("the camera has no image size; give width and height in the camera JSON")
        K = self.K
        return CameraIntrinsics(int(self.width), int(self.height), K[0, 0], K[1, 1], K[0, 2], K[1, 2])

    def with_size(self, width: int, height: int) -> "CameraSpec":
        """This camera with its image size taken from an image; refuses a size that contradicts the JSON."""
        if (self.width is not None and self.width != width) or (self.height is not None and self.height != height):
            raise InputError(
                f"the camera JSON says {self.width}x{self.height} px but the image is {width}x{height} px; fix "
                "width/height (or drop them) in the camera JSON, or use the intrinsics of this image's stream"
            )
        return CameraSpec(self.K.copy(), int(width), int(height), self.depth_scale, self.T_table_camera)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"K": self.K.tolist(), "depth_scale": self.depth_scale}
        if self.width is not None:
            out["width"], out["height"] = int(self.width), int(self.height)
        if self.T_table_camera is not None:
            out["T_table_camera"] = self.T_table_camera.tolist()
        return out


def check_intrinsics(K: Any, where: str) -> np.ndarray:
    """(3, 3) float64 pinhole K with positive focal lengths and no skew, or an ``InputError`` naming the fix."""
    try:
        K = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where} must be a 3x3 matrix of numbers [px], got {K!r}") from exc
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise InputError(f"{where} must be a finite 3x3 matrix [[fx,0,cx],[0,fy,cy],[0,0,1]], got shape {K.shape}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(
            f"{where} has focal lengths fx = {K[0, 0]:g}, fy = {K[1, 1]:g}; both must be positive [px] "
            "(copy them from the camera's calibration, e.g. rs2 intrinsics fx/fy)"
        )
    if abs(K[0, 1]) > 1e-6 * K[0, 0] or np.abs(K[1, 0]).max() > 0 or np.abs(K[2] - [0, 0, 1]).max() > 1e-9:
        raise InputError(f"{where} must be [[fx,0,cx],[0,fy,cy],[0,0,1]] (no skew, last row 0 0 1), got {K.tolist()}")
    return K


def check_pose(T: Any, where: str) -> np.ndarray:
    """(4, 4) float64 rigid transform in metres, or an ``InputError`` naming the fix."""
    try:
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where} must be a 4x4 matrix of numbers, got {T!r}") from exc
    try:  # a hand-written calibration is rounded: a looser rotation tolerance than the files'
        return check_rigid(T, where, tol=1e-3, max_translation_m=MAX_POSE_TRANSLATION_M)
    except FormatError as exc:
        raise InputError(str(exc)) from exc


def load_camera_json(path: str | Path) -> CameraSpec:
    """Read a camera JSON (schema in this module's docstring)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"camera JSON {path} does not exist; pass the file with K and depth_scale")
    try:
        obj = json.loads(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise FormatError(f"camera JSON {path} is not valid JSON ({exc}); fix or rewrite the file") from exc
    if not isinstance(obj, dict):
        raise FormatError(f"camera JSON {path}: the top level must be an object with K and depth_scale")
    unknown = sorted(set(obj) - set(KNOWN_KEYS))
    if unknown:
        raise FormatError(
            f"camera JSON {path}: unknown keys {unknown}; known: {', '.join(KNOWN_KEYS)} (put free-form data "
            "under 'meta')"
        )
    where = f"camera JSON {path}"
    if "K" in obj:
        if any(k in obj for k in ("fx", "fy", "cx", "cy")):
            raise FormatError(f"{where}: give either 'K' or 'fx', 'fy', 'cx', 'cy', not both")
        K = obj["K"]
    else:
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in obj]
        if missing:
            raise FormatError(f"{where}: no intrinsics; give 'K' (3x3) or all of fx, fy, cx, cy (missing {missing})")
        vals = [obj[k] for k in ("fx", "fy", "cx", "cy")]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            raise FormatError(f"{where}: fx, fy, cx, cy must be numbers [px], got {vals}")
        fx, fy, cx, cy = vals
        K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    if ("width" in obj) != ("height" in obj):
        raise FormatError(f"{where}: give both 'width' and 'height' [px], or neither")
    for name in ("width", "height"):
        v = obj.get(name)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise FormatError(f"{where}: {name} = {v!r} must be a whole number of pixels >= 1")
    scale = obj.get("depth_scale", DEFAULT_DEPTH_SCALE)
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0 < scale <= 1:
        raise FormatError(
            f"{where}: depth_scale = {scale!r} must be metres per depth unit in (0, 1], e.g. 0.001 for a 16-bit "
            "PNG in millimetres"
        )
    T = obj.get("T_table_camera")
    try:
        return CameraSpec(
            K=check_intrinsics(K, f"{where}: K"),
            width=obj.get("width"),
            height=obj.get("height"),
            depth_scale=float(scale),
            T_table_camera=None if T is None else check_pose(T, f"{where}: T_table_camera"),
        )
    except InputError as exc:
        msg = str(exc)
        raise FormatError(msg if msg.startswith(where) else f"{where}: {msg}") from exc


def save_camera_json(spec: CameraSpec, path: str | Path) -> Path:
    """Write ``spec`` in the schema :func:`load_camera_json` reads."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(spec.to_json(), indent=2))
    return path
