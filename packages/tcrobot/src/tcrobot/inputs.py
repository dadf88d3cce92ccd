"""Raw planner inputs as a robot has them: depth images on disk and a camera JSON file.

Depth: a 16-bit PNG in millimetres (ROS REP 118: 0 = no reading) or a .npy in metres. Camera:
the `camera` object of the `/sample` message, `{width, height, K, pose_world: {position,
orientation}}`, with the pose camera-to-world in OpenCV axes and the quaternion (x, y, z, w).
Every check here fails with an `InputError` that names the file and what is wrong with it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tcgen import Camera, Pose
from tcgen.camera import depth_m


class InputError(ValueError):
    """An input file the planner cannot use."""


def load_camera(path: str | Path) -> Camera:
    """A `tcgen.Camera` from a JSON file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such camera file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: not JSON ({e})") from None
    return camera_from_dict(data, str(path))


def _field(data: Any, key: str, where: str) -> Any:
    if not isinstance(data, dict) or key not in data:
        raise InputError(f"{where}: camera is missing the field {key!r}")
    return data[key]


def camera_from_dict(data: dict[str, Any], where: str = "camera") -> Camera:
    """A `tcgen.Camera` from the `/sample` camera object, every field checked."""
    width, height = _field(data, "width", where), _field(data, "height", where)
    K = _field(data, "K", where)
    pose = _field(data, "pose_world", where)
    position = _field(pose, "position", where)
    orientation = _field(pose, "orientation", where)
    try:
        width, height = int(width), int(height)
        K = [float(k) for k in np.asarray(K, dtype=np.float64).ravel()]
        position = [float(p) for p in position]
        orientation = [float(q) for q in orientation]
    except (TypeError, ValueError) as e:
        raise InputError(f"{where}: camera field is not a number ({e})") from None
    if width <= 0 or height <= 0:
        raise InputError(f"{where}: camera size {width}x{height} is not positive")
    if len(K) != 9 or K[0] <= 0 or K[4] <= 0:
        raise InputError(f"{where}: K must be 9 numbers fx, 0, cx, 0, fy, cy, 0, 0, 1")
    if len(position) != 3 or len(orientation) != 4:
        raise InputError(
            f"{where}: pose_world needs a 3-vector position and an x, y, z, w quaternion"
        )
    norm = float(np.linalg.norm(orientation))
    if not 0.99 < norm < 1.01:
        raise InputError(f"{where}: pose_world.orientation has norm {norm:.3f}, not 1")
    orientation = [q / norm for q in orientation]
    return Camera(width, height, K, Pose(position, orientation))


def load_depth(path: str | Path, camera: Camera) -> np.ndarray:
    """Float32 depth in metres from a 16-bit PNG (mm) or a .npy (m), checked against the camera."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such depth file")
    if path.suffix.lower() == ".npy":
        try:
            depth = np.load(path, allow_pickle=False)
        except ValueError as e:
            raise InputError(f"{path}: not a numpy array file ({e})") from None
        if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
            raise InputError(f"{path}: a .npy depth must be a 2-D float array in metres")
        depth = np.nan_to_num(depth.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        if depth.max(initial=0) > 50:
            raise InputError(f"{path}: depth up to {depth.max():.0f}: .npy depth is in metres")
    elif path.suffix.lower() == ".png":
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise InputError(f"{path}: not a readable PNG")
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise InputError(
                f"{path}: a PNG depth must be single-channel 16-bit millimetres, "
                f"not {raw.dtype} with {1 if raw.ndim == 2 else raw.shape[2]} channel(s)"
            )
        depth = depth_m(raw)
    else:
        raise InputError(f"{path}: depth must be a 16-bit .png (mm) or a .npy (m)")
    return check_depth(depth, camera, str(path))


def check_depth(depth: np.ndarray, camera: Camera, where: str = "depth") -> np.ndarray:
    """The depth map itself, if its size is the camera's and it has readings."""
    h, w = depth.shape
    if (w, h) != (camera.width, camera.height):
        raise InputError(
            f"{where}: depth is {w}x{h} but the camera is {camera.width}x{camera.height}"
        )
    if not np.any(depth > 0):
        raise InputError(f"{where}: depth is all zero (no readings)")
    if np.any(depth < 0):
        raise InputError(f"{where}: depth has negative values")
    return depth
