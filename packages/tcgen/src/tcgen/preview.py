"""A picture of one sample: both depth maps side by side with every label drawn on them."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from .sample import Camera, Sample

GREEN = (60, 200, 60)
RED = (60, 60, 230)
YELLOW = (0, 220, 255)
WHITE = (255, 255, 255)
AXIS_LENGTH = 0.05  # metres, the drawn rotation axis


def heights(depth_mm: np.ndarray, camera: Camera) -> np.ndarray:
    """Height of every pixel's surface above the table top (world z), in metres."""
    T = camera.world_from_camera
    return camera.points(depth_mm) @ T[2, :3].astype(np.float32) + np.float32(T[2, 3])


def colourise(depth_mm: np.ndarray, camera: Camera, top: float) -> np.ndarray:
    """BGR image coloured by height above the table (0 to `top` metres), shaded by slope.

    The table spans decimetres of depth while the objects on it stand centimetres tall, so
    colouring by depth hides them; height above the table (from the camera pose) does not.
    Pixels with no reading are black, the floor past the table's edge is dimmed.
    """
    valid = depth_mm > 0
    height = heights(depth_mm, camera)
    scaled = np.clip(height / top, 0, 1)
    coloured = cv2.applyColorMap((255 * scaled).astype(np.uint8), cv2.COLORMAP_TURBO)
    depth = depth_mm.astype(np.float32)
    filled = cv2.medianBlur(np.where(valid, depth, np.median(depth[valid])).astype(np.float32), 3)
    gx = cv2.Sobel(filled, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(filled, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    shade = 1.0 / np.sqrt(1.0 + (gx**2 + gy**2) / 4.0)  # 1 on flat ground, darker on slopes
    shaded = (coloured.astype(np.float32) * (0.35 + 0.65 * shade[..., None])).astype(np.uint8)
    shaded[height < -0.02] //= 3  # the floor past the table's edge, dimmed
    shaded[~valid] = 0
    return shaded


def _tallest(depth_mm: np.ndarray, mask: np.ndarray, camera: Camera) -> float:
    """Height of the tallest object (99th percentile of its pixels), at least 1 cm."""
    on_objects = (mask > 0) & (depth_mm > 0)
    if not on_objects.any():
        return 0.01
    return max(float(np.percentile(heights(depth_mm, camera)[on_objects], 99)), 0.01)


def draw_sample(sample: Sample) -> np.ndarray:
    """BGR picture: tool scene left, parts scene right, target pair in green with its fitness."""
    scale = max(1, round(480 / sample.camera.height))
    tallest = max(
        _tallest(sample.tool_depth, sample.tool_mask, sample.camera),
        _tallest(sample.parts_depth, sample.parts_mask, sample.camera),
    )
    tool = _upscale(colourise(sample.tool_depth, sample.camera, tallest), scale)
    parts = _upscale(colourise(sample.parts_depth, sample.camera, tallest), scale)
    font = cv2.FONT_HERSHEY_SIMPLEX

    _rectangle(tool, sample.tool.box, YELLOW, scale)
    _point(tool, sample.tool.attach_uv, scale)
    _text(tool, f"tool: {sample.tool.family} ({sample.tool.source})", (8, 22), WHITE)

    target = sample.target
    for part in sample.parts:
        colour = GREEN if part.index in target.parts else RED
        _rectangle(parts, part.box, colour, scale)
        x1, y1 = part.box[0] * scale, part.box[1] * scale
        _text(parts, str(part.index), (x1 + 4, y1 - 6), colour, 0.5, 1)
    K = np.asarray(sample.camera.K).reshape(3, 3)
    for uv, xyz, q in zip(target.attach_uv, target.attach_xyz, target.quaternions, strict=True):
        _point(parts, uv, scale)
        _rotation_marker(parts, K, xyz, q, scale)
    label = f"target {target.parts[0]}+{target.parts[1]}  fitness {target.fitness:.2f}"
    _text(parts, label, (8, 22), GREEN)
    footer = np.zeros((28, tool.shape[1] + parts.shape[1], 3), np.uint8)
    info = (
        f"seed {sample.job_seed} index {sample.scene_index}  noise {sample.noise['model']}  "
        f"{sample.camera.width}x{sample.camera.height}  parts: "
        + ", ".join(f"{p.index}:{p.family}/{p.source}" for p in sample.parts)
    )
    cv2.putText(footer, info[:160], (8, 19), font, 0.45, WHITE, 1)
    return np.vstack([np.hstack([tool, parts]), footer])


def _text(image, text, origin, colour, scale=0.6, thickness=2) -> None:
    """Text on a dark backdrop, readable on any colour of the depth map."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    (w, h), base = cv2.getTextSize(text, font, scale, thickness)
    x, y = origin
    cv2.rectangle(image, (x - 3, y - h - 4), (x + w + 3, y + base + 1), (20, 20, 20), -1)
    cv2.putText(image, text, (x, y), font, scale, colour, thickness)


def write_preview(sample: Sample, path) -> None:
    if not cv2.imwrite(str(path), draw_sample(sample)):
        raise OSError(f"could not write {path}")


def _upscale(image: np.ndarray, scale: int) -> np.ndarray:
    if scale == 1:
        return image
    return cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def _rectangle(image, box, colour, scale) -> None:
    x1, y1, x2, y2 = (c * scale for c in box)
    cv2.rectangle(image, (x1, y1), (x2 - 1, y2 - 1), colour, 2)


def _pixel(uv, scale) -> tuple[int, int]:
    return round((uv[0] + 0.5) * scale - 0.5), round((uv[1] + 0.5) * scale - 0.5)


def _point(image, uv, scale) -> None:
    cv2.circle(image, _pixel(uv, scale), 5, (0, 0, 255), -1)
    cv2.circle(image, _pixel(uv, scale), 6, WHITE, 1)


def _rotation_marker(image, K, xyz, q, scale) -> None:
    """The target rotation as its axis (an arrow from the attach point) and its angle."""
    rotvec = Rotation.from_quat(q).as_rotvec()
    angle = float(np.linalg.norm(rotvec))
    start = np.asarray(xyz)
    if angle > 1e-6:
        end = start + AXIS_LENGTH * rotvec / angle
        cv2.arrowedLine(
            image, _pixel(_project(K, start), scale), _pixel(_project(K, end), scale), YELLOW, 2
        )
    x, y = _pixel(_project(K, start), scale)
    cv2.putText(
        image,
        f"{np.degrees(angle):.0f}deg",
        (x + 8, y - 8),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        YELLOW,
        1,
    )


def _project(K, p) -> list[float]:
    return [K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]]
