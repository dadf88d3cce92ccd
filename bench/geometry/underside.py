"""What the parts image cannot show: each part's underside, for measuring whether the side a part
lies on is what its rotation misses. The sample's scene is made again from its seed (tcgen is
deterministic), and its parts are rendered from below the table, the table taken away, by a
camera that is the parts camera reflected through the table's plane, with the sample's depth
noise. This is a view no robot has as such; it stands for the look a robot would get by turning
a part over, and bounds what any second view can add.
"""

from __future__ import annotations

import numpy as np
from tcgen.config import GeneratorConfig
from tcgen.generate import generate_scene
from tcgen.geometry import apply
from tcgen.sensing import Mesh, apply_noise, camera_from_config, make_renderer
from tcgen.sensing.noise import noise_parameters
from tcgen.tools.base import to_arrays

REFLECT_Z = np.diag([1.0, 1.0, -1.0])  # the table's plane is the world's z = 0
FLIP_X = np.diag([-1.0, 1.0, 1.0])  # keeps the reflected camera right-handed


def under_camera(world_cam: np.ndarray) -> np.ndarray:
    """world-from-camera of the camera below the table that mirrors `world_cam` (world-from-camera)
    through the table's plane, looking up."""
    T = np.eye(4)
    T[:3, :3] = REFLECT_Z @ world_cam[:3, :3] @ FLIP_X
    T[:3, 3] = REFLECT_Z @ world_cam[:3, 3]
    return T


def underside_points(
    config: GeneratorConfig, job_seed: int, scene_index: int, parts_depth_mm: np.ndarray
) -> np.ndarray | None:
    """(N, 3) points of the parts' undersides in the parts camera's frame (metres), with the
    sample's noise; None if the scene made again differs from the sample's parts image."""
    scene = generate_scene(config, job_seed, scene_index)
    if not np.array_equal(scene.sample.parts_depth, parts_depth_mm):
        return None
    below = camera_from_config(config, under_camera(scene.camera_world))
    meshes = []
    for k, (c, T) in enumerate(zip(scene.table.candidates, scene.parts_world, strict=True)):
        vertices, faces = to_arrays(c.solid)
        meshes.append(Mesh(apply(below.camera_from_world @ T, vertices), faces, k + 1))
    view = make_renderer(config.renderer).render(meshes, below.intrinsics, *config.size)
    rng = np.random.default_rng([job_seed, scene_index, 1])
    depth = apply_noise(view.depth, noise_parameters(config.noise, config.size[0]), rng)
    return scene.sample.camera.to_camera(below.to_world(below.points(depth)[depth > 0]))


def underside_maps(
    points: np.ndarray, frames: np.ndarray, centres: np.ndarray, side: float, size: int
) -> np.ndarray:
    """(N, 2, size, size): per crop (camera-frame `frames` (N, 3, 3) and table points `centres`
    (N, 3), as the branch's second look turns and centres it), the lowest underside point's
    height above the table per cell (metres, 0 where none) and whether a point reached it."""
    out = np.zeros((len(frames), 2, size, size), np.float32)
    for k, (F, c) in enumerate(zip(frames, centres, strict=True)):
        local = (points - c) @ F  # (x, y) on the table turned onto the heading, z the height
        col = np.floor(local[:, 0] * size / side + size / 2).astype(int)
        row = np.floor(local[:, 1] * size / side + size / 2).astype(int)
        inside = (col >= 0) & (col < size) & (row >= 0) & (row < size)
        cell = row[inside] * size + col[inside]
        lowest = np.full(size * size, np.inf)
        np.minimum.at(lowest, cell, local[inside, 2])
        seen = np.isfinite(lowest)
        out[k, 0] = np.where(seen, np.maximum(lowest, 0.0), 0.0).reshape(size, size)
        out[k, 1] = seen.reshape(size, size)
    return out
