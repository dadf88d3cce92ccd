"""Camera intrinsics from sensor presets and random poses above the table."""

from __future__ import annotations

import numpy as np

from ..config import CAMERA_PRESETS, GeneratorConfig
from ..geometry import pose_of
from ..sample import Camera, Pose

DISTANCE = (0.75, 1.05)  # metres from the table point the camera looks at
MAX_TILT = np.deg2rad(30.0)  # from straight down
AIM_JITTER = 0.05  # metres around the table centre


def intrinsics(config: GeneratorConfig) -> np.ndarray:
    """3x3 K of the preset, rescaled to the configured resolution (same field of view)."""
    preset = CAMERA_PRESETS[config.camera]
    width, height = config.size
    sx, sy = width / preset["width"], height / preset["height"]
    # pixel centres stay centres: c' = (c + 0.5) * s - 0.5
    return np.array(
        [
            [preset["fx"] * sx, 0.0, (preset["cx"] + 0.5) * sx - 0.5],
            [0.0, preset["fy"] * sy, (preset["cy"] + 0.5) * sy - 0.5],
            [0.0, 0.0, 1.0],
        ]
    )


def look_at(position: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """World-from-camera 4x4 with OpenCV axes (x right, y down, z forward) aimed at target."""
    z = target - position
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = position
    return T


def random_camera_pose(rng: np.random.Generator) -> np.ndarray:
    """A camera above the table looking down at it, tilted up to 30 degrees, any roll."""
    target = np.array([*rng.uniform(-AIM_JITTER, AIM_JITTER, size=2), 0.0])
    tilt = rng.uniform(0.0, MAX_TILT)
    azimuth = rng.uniform(0.0, 2 * np.pi)
    distance = rng.uniform(*DISTANCE)
    direction = np.array(
        [np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)]
    )
    return look_at(target + distance * direction, target, rng.uniform(0.0, 2 * np.pi))


def camera_from_config(config: GeneratorConfig, pose_world: np.ndarray) -> Camera:
    """A `tcgen.Camera` label for this config's sensor at the given world pose."""
    width, height = config.size
    position, orientation = pose_of(pose_world)
    return Camera(
        width=width,
        height=height,
        K=[float(k) for k in intrinsics(config).ravel()],
        pose_world=Pose([float(p) for p in position], [float(q) for q in orientation]),
    )
