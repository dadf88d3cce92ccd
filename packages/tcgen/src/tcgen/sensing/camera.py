"""Camera intrinsics from sensor presets, and random view directions above the table."""

from __future__ import annotations

import numpy as np

from ..config import CAMERA_PRESETS, MAX_TILT_DEG, GeneratorConfig
from ..geometry import pose_of
from ..sample import Camera, Pose

MAX_TILT = np.deg2rad(MAX_TILT_DEG)  # from straight down
AIM_JITTER = 0.02  # metres around the middle of the objects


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


def random_view(
    rng: np.random.Generator, centre: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """(aim point on the table, unit direction from it to the camera, roll) of a camera looking
    down at the table near `centre` (world xy), tilted up to MAX_TILT_DEG from straight down,
    any roll; the distance along the direction is `tcgen.framing`'s to choose."""
    target = np.array([*(centre + rng.uniform(-AIM_JITTER, AIM_JITTER, size=2)), 0.0])
    tilt = rng.uniform(0.0, MAX_TILT)
    azimuth = rng.uniform(0.0, 2 * np.pi)
    direction = np.array(
        [np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)]
    )
    return target, direction, float(rng.uniform(0.0, 2 * np.pi))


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
