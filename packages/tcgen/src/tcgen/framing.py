"""Where the camera stands: a random view of the table, as close as the scenes allow.

The paper frames a part in a square of about 200 px at 640x480, so its parts fill a good share
of the image. A camera drawn at a fixed distance range either crops the long tools or leaves the
short ones a few cells of the model's features, so the distance is fitted instead: a random
direction (tilt, azimuth, roll, an aim point near the middle of the objects) is drawn, then
the closest distance from which every object of both scenes is fully in view, at least the
sensor's `near` depth away. Of VIEWS such views the camera takes the closest (a roll that lays
the objects along the image's long side frames them larger), and stands a random
1 to `frame_slack` times that far (at most the config's `max_distance`).
"""

from __future__ import annotations

import numpy as np

from .config import GeneratorConfig
from .sensing.camera import look_at, random_view

CAMERA_TRIES = 30
VIEWS = 16  # random views fitted; the camera takes the one that frames the objects largest
IMAGE_MARGIN = 2  # pixels every object keeps from the image border


def frame_scenes(
    rng: np.random.Generator, config: GeneratorConfig, K: np.ndarray, points_world: np.ndarray
) -> np.ndarray | None:
    """A world-from-camera pose that sees all `points_world` (every object's vertices, both
    scenes); None when no view of CAMERA_TRIES fits them within the distance range."""
    lo, hi = config.near_depth, config.max_distance
    xy = points_world[:, :2]
    centre = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
    fitted: list[tuple[float, np.ndarray, np.ndarray]] = []
    for _ in range(CAMERA_TRIES):
        target, direction, roll = random_view(rng, centre)
        axes = look_at(target + direction, target, roll)  # the axes do not depend on distance
        d = closest_distance(points_world, target, axes[:3, :3], K, config.size, config.near_depth)
        if max(d, lo) <= hi:
            fitted.append((max(d, lo), target, axes))
        if len(fitted) == VIEWS:
            break
    if not fitted:
        return None
    d, target, axes = min(fitted, key=lambda f: f[0])
    d = min(hi, d * rng.uniform(1.0, config.frame_slack))
    pose = axes.copy()
    pose[:3, 3] = target - d * axes[:3, 2]
    return pose


def closest_distance(
    points_world: np.ndarray,
    target: np.ndarray,
    axes: np.ndarray,
    K: np.ndarray,
    size: tuple[int, int],
    near_depth: float,
) -> float:
    """The least distance from `target`, back along the optical axis (the columns of `axes`
    are the camera's x, y, z in the world), at which every point is at least `near_depth` deep
    and IMAGE_MARGIN pixels inside the image.

    At distance d a point's camera coordinates are q + (0, 0, d), with q its coordinates seen
    from the target itself, so each image border gives each point a bound on d in closed form:
    u = fx q_x / (q_z + d) + cx >= m holds exactly when d >= fx q_x / (m - cx) - q_z (m < cx).
    """
    q = (points_world - target) @ axes
    width, height = size
    m = IMAGE_MARGIN
    bounds = [near_depth - q[:, 2]]
    for k, (f, c, extent) in enumerate(((K[0, 0], K[0, 2], width), (K[1, 1], K[1, 2], height))):
        for edge in (m - c, extent - 1 - m - c):
            bounds.append(f * q[:, k] / edge - q[:, 2])
    return float(np.max(bounds))
