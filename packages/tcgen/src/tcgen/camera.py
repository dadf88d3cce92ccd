"""The one pinhole camera of a sample, and every conversion between its pixels, depth and frames.

Each package used to do this maths itself (millimetres to metres, world-from-camera, projection,
back-projection, pixel rays); they all call this instead, so there is one convention: OpenCV
camera axes (x right, y down, z forward), pixel (u, v) with its origin at the top-left pixel's
centre, depth along z.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial.transform import Rotation

Vec3 = list[float]
Quat = list[float]


def depth_m(depth: np.ndarray) -> np.ndarray:
    """Depth as float32 metres: uint16 millimetres (the shards' unit) are converted, float
    depth is taken to be metres already; 0 stays 0 (no reading)."""
    depth = np.asarray(depth)
    if depth.dtype == np.uint16:
        return depth.astype(np.float32) / 1000.0
    return depth.astype(np.float32)


@dataclass
class Pose:
    """Rigid pose: position in metres, orientation as a unit (x, y, z, w) quaternion."""

    position: Vec3
    orientation: Quat

    @property
    def matrix(self) -> np.ndarray:
        """The pose as a 4x4 homogeneous transform."""
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(self.orientation).as_matrix()
        T[:3, 3] = self.position
        return T


@dataclass
class Camera:
    """Pinhole depth camera shared by both scenes of a sample."""

    width: int
    height: int
    K: list[float]  # row-major 3x3: fx, 0, cx, 0, fy, cy, 0, 0, 1
    pose_world: Pose  # camera-to-world, OpenCV camera axes (x right, y down, z forward)

    @property
    def intrinsics(self) -> np.ndarray:
        return np.asarray(self.K, dtype=np.float64).reshape(3, 3)

    @property
    def world_from_camera(self) -> np.ndarray:
        return self.pose_world.matrix

    @property
    def camera_from_world(self) -> np.ndarray:
        T = self.world_from_camera
        out = np.eye(4)
        out[:3, :3] = T[:3, :3].T
        out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
        return out

    def to_world(self, points_cam: np.ndarray) -> np.ndarray:
        """(N, 3) camera-frame points in the world frame."""
        T = self.world_from_camera
        return np.asarray(points_cam, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points in the camera frame."""
        T = self.camera_from_world
        return np.asarray(points_world, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Pixel (u, v) of (N, 3) camera-frame points."""
        p = np.atleast_2d(np.asarray(points_cam, dtype=np.float64))
        K = self.intrinsics
        return np.stack(
            [K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2], K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]], axis=1
        )

    def ray(self, uv: np.ndarray) -> np.ndarray:
        """(N, 3) rays (x/z, y/z, 1) through pixels (u, v): a point at depth z is ray * z."""
        uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        K = self.intrinsics
        return np.stack(
            [(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))],
            axis=1,
        )

    def rays(self) -> np.ndarray:
        """(H, W, 3) float32 rays of every pixel (shared, read-only)."""
        K = self.intrinsics
        return _rays(
            float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), self.width, self.height
        )

    def points(self, depth: np.ndarray) -> np.ndarray:
        """(H, W, 3) camera-frame point of every pixel of a depth map (holes at the origin)."""
        return self.rays() * depth_m(depth)[..., None]

    def backproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray | None:
        """Camera-frame point at pixel uv, its depth read at the nearest pixel; None on a hole
        or outside the image."""
        d = depth_m(depth)
        h, w = d.shape
        u, v = round(float(uv[0])), round(float(uv[1]))
        if not (0 <= u < w and 0 <= v < h) or d[v, u] <= 0:
            return None
        return self.ray(uv)[0] * float(d[v, u])


@lru_cache(maxsize=4)
def _rays(fx: float, fy: float, cx: float, cy: float, w: int, h: int) -> np.ndarray:
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)
    rays.flags.writeable = False
    return rays
